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


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def main() -> None:
    """Entry point of the ``hmhs`` console script."""
    try:
        code = app(standalone_mode=False)
    except HmhsError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        sys.exit(2)
    except Exception as exc:
        # Usage errors of the (vendored) click parser: no such option, bad value, missing argument.
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):
            print(f"error: {_one_line(exc.format_message())}", file=sys.stderr)
            sys.exit(2)
        if type(exc).__name__ == "Abort":
            sys.exit(130)
        raise
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
