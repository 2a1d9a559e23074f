"""Command-line interface: ``hmhs <command>``.

Every command reports bad input as one line on stderr and exits with status 2 (``HmhsError`` and
typer's own usage errors); nothing else is caught, so a bug still shows its traceback.
Commands are registered on ``app`` below, one function each.
"""

from __future__ import annotations

import sys

import typer

from hmhs.errors import HmhsError

app = typer.Typer(
    name="hmhs",
    help="Safety control of hidden mode hybrid systems (Verma & Del Vecchio).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
run_app = typer.Typer(help="Run a closed-loop scenario and write its summary and figures.")
app.add_typer(run_app, name="run")


def fail(message: str) -> None:
    """Print ``message`` as one line on stderr and exit with status 2."""
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(code=2)


# --- commands (one function each; keep imports of heavy modules inside the function) ---------


@app.command()
def analyze(
    example: str = typer.Argument(..., help="Instance to analyse: example2."),
    json_output: bool = typer.Option(False, "--json", help="Print the trace as JSON."),
) -> None:
    """Print Alg. 1's iteration trace on a built-in instance."""
    from hmhs.examples import example2

    if example != "example2":
        fail(f"example: must be one of ['example2'] (got {example!r})")
    example2.print_trace(json_output=json_output)


def main() -> None:
    """Entry point of the ``hmhs`` console script."""
    try:
        app(standalone_mode=False)
    except HmhsError as exc:
        fail_line = " ".join(str(exc).split())
        print(f"error: {fail_line}", file=sys.stderr)
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except SystemExit:
        raise
    except Exception as exc:  # click usage errors arrive as click.exceptions.*
        import click

        if isinstance(exc, click.exceptions.ClickException):
            print(f"error: {' '.join(exc.format_message().split())}", file=sys.stderr)
            sys.exit(2)
        if isinstance(exc, click.exceptions.Abort):
            sys.exit(130)
        raise


if __name__ == "__main__":  # pragma: no cover
    main()
