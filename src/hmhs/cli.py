"""Command-line interface: ``hmhs <command>``.

Every command reports bad input as one line on stderr and exits with status 2 (``HmhsError`` and
typer's own usage errors); nothing else is caught, so a bug still shows its traceback.
Commands are registered on ``app`` below, one function each.
"""

from __future__ import annotations

import sys
import warnings
from typing import Annotated, Any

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


def _version(value: bool) -> None:
    if value:
        from hmhs import __version__

        typer.echo(f"hmhs {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Safety control of hidden mode hybrid systems (Verma & Del Vecchio)."""


# measurement options of run / evaluate / falsify (docs/noise.md), declared once
PositionError = Annotated[float | None, typer.Option(
    "--position-error", help="Bound of every position reading error, m (docs/noise.md).")]
SpeedError = Annotated[float | None, typer.Option(
    "--speed-error", help="Bound of every speed reading error, m/s.")]
MeasurementDelay = Annotated[float | None, typer.Option(
    "--measurement-delay", help="Sensing delay, s (multiple of dt).")]
ActuationDelay = Annotated[float | None, typer.Option(
    "--actuation-delay", help="Actuation delay, s (multiple of dt).")]
ErrorPolicy = Annotated[str | None, typer.Option(
    "--error-policy", help="Simulated errors: random, bias or adversarial (default random).")]
IgnoreErrors = Annotated[bool, typer.Option(
    "--ignore-errors", help="Negative control: supervisor and estimator treat readings as the state.")]


def _measurement(position_error: Any, speed_error: Any, measurement_delay: Any, actuation_delay: Any,
                 error_policy: Any, ignore_errors: bool) -> Any:
    """The --position-error ... options as an ``ErrorSetting`` (None when none is given); a bad
    value fails with one line before any work. The delays are checked against the model's own
    dt by the command body (``hmhs.app.limits.check_delays``), not against a fixed 0.1 s."""
    from hmhs.measurement import setting_from_options

    if error_policy is not None and not error_policy.strip():
        fail("--error-policy: must be one of random, bias, adversarial (got '')")
    return call(setting_from_options, position_error, speed_error, measurement_delay, actuation_delay,
                error_policy, ignore_errors)


def fail(message: str) -> None:
    """Print ``message`` as one line on stderr, its field named as typed (:func:`as_typed`), and
    exit with status 2."""
    typer.echo(f"error: {as_typed(' '.join(str(message).split()), sys.argv[1:])}", err=True)
    raise typer.Exit(code=2)


def call(body: Any, *args: Any, **kwargs: Any) -> Any:
    """Run a command body of ``hmhs.app``; bad input (``HmhsError``) becomes one line + exit 2."""
    try:
        return body(*args, **kwargs)
    except HmhsError as exc:
        fail(str(exc))


# --- commands: typer declarations; the bodies live in hmhs.app (imported inside each function) ---


@app.command()
def analyze(
    example: str = typer.Argument(..., help="Instance to analyse: example2."),
    json_output: bool = typer.Option(False, "--json", help="Print the trace as JSON."),
) -> None:
    """Print Alg. 1's iteration trace on a built-in instance."""
    from hmhs.app import files

    call(files.analyze, example, json_output=json_output)


@app.command()
def check(
    file: str = typer.Argument(..., help="Scenario file (TOML) to validate."),
) -> None:
    """Validate a scenario file; print the Def. 10, Thm. 3 and Thm. 5 checks (exit 0 if valid)."""
    from hmhs.app import files

    for line in call(files.check, file):
        typer.echo(line)


@app.command()
def init(
    path: str = typer.Argument(None, help="File to write (default scenario.toml, or NAME.toml "
                                          "with --example)."),
    example: str = typer.Option(None, "--example", help="Shipped scenario to write out: "
                                                        "intersection, crossing, four-way."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Write a shipped, commented scenario file (default: the paper's intersection) to PATH."""
    from hmhs.app import files

    typer.echo(call(files.init, path, example=example, force=force))


@run_app.callback(invoke_without_command=True)
def run_config(
    ctx: typer.Context,
    config_file: str = typer.Option(None, "--config", help="Scenario file (TOML) to run."),
    out: str = typer.Option(None, "--out", help="Output folder (default: runs/<name>)."),
    seed: int = typer.Option(None, "--seed", help="Seed of the disturbance (default: run.seed)."),
    duration: float = typer.Option(None, "--duration", help="Simulated time, s (default: run.duration)."),
    no_supervisor: bool = typer.Option(False, "--no-supervisor", help="Simulate the driver alone."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Write summary.json only."),
) -> None:
    """Run a built-in scenario (subcommand) or a scenario file (--config FILE)."""
    if ctx.invoked_subcommand is not None:
        if config_file is not None:
            fail(f"--config: cannot be combined with the built-in scenario {ctx.invoked_subcommand!r}")
        return
    if config_file is None:
        fail("run: give a built-in scenario (hmhs run intersection) or --config FILE")
    from hmhs.app import run

    typer.echo(call(run.run_config, config_file, out, seed=seed, duration=duration,
                              supervised=False if no_supervisor else None, figures=not no_figures))


@run_app.command("intersection")
def run_intersection(
    out: str = typer.Option("runs/intersection", "--out", help="Output folder."),
    seed: int = typer.Option(0, "--seed", help="Seed of vehicle 2's random disturbance."),
    duration: float = typer.Option(40.0, "--duration", help="Simulated time, s."),
    dt: float = typer.Option(None, "--dt", help="Sampling period, s (default 0.1)."),
    window: float = typer.Option(None, "--window", help="Estimator window T, s (default 1.0)."),
    k2: float = typer.Option(None, "--k2", help="Air drag of vehicle 1 (default 1e-4)."),
    vmin: float = typer.Option(None, "--vmin", help="Lower speed bound, m/s (default 2)."),
    vmax: float = typer.Option(None, "--vmax", help="Upper speed bound, m/s (default 30)."),
    d_bar: float = typer.Option(None, "--d-bar", help="Disturbance bound (default 0.4)."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Write summary.json only."),
    position_error: PositionError = None,
    speed_error: SpeedError = None,
    measurement_delay: MeasurementDelay = None,
    actuation_delay: ActuationDelay = None,
    error_policy: ErrorPolicy = None,
    ignore_errors: IgnoreErrors = False,
) -> None:
    """The paper's intersection (Sec. VIII, Fig. 3): default scenario, summary and figures."""
    from hmhs.app import run

    overrides = {
        k: v
        for k, v in {"dt": dt, "window": window, "k2": k2, "vmin": vmin, "vmax": vmax,
                     "d_bar": d_bar}.items()
        if v is not None
    }
    typer.echo(call(run.run_intersection, out=out, seed=seed, duration=duration, overrides=overrides,
                    figures=not no_figures,
                    measurement=_measurement(position_error, speed_error, measurement_delay,
                                             actuation_delay, error_policy, ignore_errors)))


@run_app.command("four-way")
def run_four_way(
    out: str = typer.Option("runs/four-way", "--out", help="Output folder."),
    seed: int = typer.Option(0, "--seed", help="Seed of the agents' random disturbances."),
    duration: float = typer.Option(30.0, "--duration", help="Simulated time, s."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Write summary.json only."),
) -> None:
    """An unsignalised four-way intersection: the automated vehicle crosses two lanes of cross
    traffic and meets an oncoming left-turner (3 human drivers, 3 conflict zones)."""
    from hmhs.app import run

    typer.echo(call(run.run_four_way, out=out, seed=seed, duration=duration, figures=not no_figures))


# --- validation campaigns (hmhs.campaign): evaluate, falsify ---------------------------------


@app.command()
def evaluate(
    example: str = typer.Argument(None, help="Shipped scenario: intersection or four-way (or give "
                                             "--config FILE)."),
    config_file: str = typer.Option(
        None, "--config", help="Scenario file (TOML) with a \\[campaign] table."  # \\[: not rich markup
    ),
    episodes: int = typer.Option(None, "--episodes", help="Number of episodes (default: the file's; "
                                                          "intersection: 10000)."),
    supervisor: str = typer.Option(
        None, "--supervisor", help="all, or comma-separated names: none, unaware, estimator, "
                                   "set-membership, oracle; scenes also ignore:AGENT (negative "
                                   "control); rss (Responsibility-Sensitive Safety, the rss "
                                   "extra; not in all). Default: the file's; all."
    ),
    out: str = typer.Option(None, "--out", help="Folder for metrics.json and figures "
                                                "(default: runs/<name>/evaluate)."),
    seed: int = typer.Option(None, "--seed", help="Campaign seed (chunk seeds derive from it; default 0)."),
    chunk_size: int = typer.Option(None, "--chunk-size", help="Episodes per chunk (default 5000)."),
    duration: float = typer.Option(None, "--duration", help="Simulated time per episode, s (default 60)."),
    workers: int = typer.Option(0, "--workers", help="Start a LocalCluster of N workers (0: in process)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Address of an existing Dask scheduler."),
    disturbance_scale: float = typer.Option(
        None, "--disturbance-scale", help="Real disturbance bound / model bound (>1: negative control)."
    ),
    no_progress: bool = typer.Option(False, "--no-progress", help="Hide the progress bar."),
    position_error: PositionError = None,
    speed_error: SpeedError = None,
    measurement_delay: MeasurementDelay = None,
    actuation_delay: ActuationDelay = None,
    error_policy: ErrorPolicy = None,
    ignore_errors: IgnoreErrors = False,
    resume: bool = typer.Option(False, "--resume", help="Continue the interrupted run stored in --out "
                                                        "(same metrics as an uninterrupted run)."),
    listen: str = typer.Option("127.0.0.1", "--listen", help="Host the --workers LocalCluster (scheduler, "
                               "workers, dashboard) binds to: a loopback address ([::1] for IPv6); "
                               "any other needs --allow-remote."),
    allow_remote: bool = typer.Option(False, "--allow-remote", help="Allow a non-loopback --listen "
                                      "(e.g. 0.0.0.0): exposes the cluster, unauthenticated."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a finished run of another "
                                   "specification stored in --out (refused otherwise)."),
) -> None:
    """Monte Carlo comparison of supervisors on the same episodes (metrics.json, figures, table).

    A shipped scenario and --config FILE run the same code: the settings come from the file's
    campaign table, options given here override them.
    """
    from hmhs.app import evaluate as body

    if config_file is not None and example is not None:
        fail(f"--config: cannot be combined with the model argument {example!r}")
    if config_file is None and example is None:
        fail("example: give a model (hmhs evaluate intersection) or --config FILE")
    call(
        body.evaluate, config_file if config_file is not None else example, is_file=config_file is not None,
        out=out, workers=workers, scheduler=scheduler, progress=not no_progress,
        episodes=episodes, supervisors=supervisor, seed=seed, chunk_size=chunk_size,
        duration=duration, disturbance_scale=disturbance_scale,
        measurement=_measurement(position_error, speed_error, measurement_delay, actuation_delay,
                                 error_policy, ignore_errors),
        resume=resume, listen=listen, allow_remote=allow_remote, overwrite=overwrite,
    )


@app.command()
def falsify(
    example: str = typer.Argument(None, help="Model: intersection or four-way (or give --config FILE)."),
    config_file: str = typer.Option(None, "--config", help="Scenario or scene file (TOML): search its "
                                    "campaign model."),
    supervisor: str = typer.Option("all", "--supervisor", help="all or supervisor names "
                                                               "(comma-separated)."),
    out: str = typer.Option(None, "--out", help="Folder for falsification.json and a figure "
                                                "(default: runs/<model>/falsify)."),
    seed: int = typer.Option(0, "--seed", help="Search seed."),
    corners: int = typer.Option(1024, "--corners", help="Corner evaluations."),
    sobol: int = typer.Option(2048, "--sobol", help="Sobol evaluations (rounded up to 2^m)."),
    de_popsize: int = typer.Option(8, "--de-popsize", help="Differential evolution popsize."),
    de_maxiter: int = typer.Option(20, "--de-maxiter", help="Differential evolution generations."),
    horizon: float = typer.Option(40.0, "--horizon", help="Simulated time per candidate, s."),
    disturbance_scale: float = typer.Option(1.0, "--disturbance-scale", help="Real / model d bound."),
    no_controls: bool = typer.Option(False, "--no-controls", help="Skip the negative controls."),
    position_error: PositionError = None,
    speed_error: SpeedError = None,
    measurement_delay: MeasurementDelay = None,
    actuation_delay: ActuationDelay = None,
    error_policy: ErrorPolicy = None,
    ignore_errors: IgnoreErrors = False,
    resume: bool = typer.Option(False, "--resume", help="Continue the interrupted search stored in --out."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a finished search of another "
                                   "specification stored in --out (refused otherwise)."),
) -> None:
    """Search for collisions (corners, Sobol, differential evolution) plus negative controls."""
    from hmhs.app import falsify as body

    if config_file is not None and example is not None:
        fail(f"--config: cannot be combined with the model argument {example!r}")
    if config_file is None and example is None:
        fail("example: give a model (hmhs falsify intersection) or --config FILE")
    call(
        body.falsify, config_file if config_file is not None else example, is_file=config_file is not None,
        supervisor=supervisor, out=out, seed=seed, corners=corners, sobol=sobol,
        de_popsize=de_popsize, de_maxiter=de_maxiter, horizon=horizon,
        disturbance_scale=disturbance_scale, negative_controls=not no_controls,
        measurement=_measurement(position_error, speed_error, measurement_delay, actuation_delay,
                                 error_policy, ignore_errors),
        resume=resume, overwrite=overwrite,
    )


@app.command()
def figure(
    example: str = typer.Argument(..., help="Figure to reproduce: example3 (Fig. 2)."),
    out: str = typer.Option(..., "--out", help="Folder for the PNG files."),
    u_min: float = typer.Option(0.05, "--u-min", help="Lower input bound u_min in (0, 1] (Example 3)."),
    no_progress: bool = typer.Option(False, "--no-progress", help="Hide the progress bar."),
) -> None:
    """Reproduce a paper figure: example3 writes Fig. 2 (both panels) as PNG files."""
    from hmhs.app import figure as body

    for path in call(body.figure, example, out, u_min=u_min, progress=not no_progress):
        typer.echo(str(path))


@app.command()
def report(
    folder: str = typer.Argument(..., help="A run, campaign or falsification output folder."),
    out: str = typer.Option(None, "--out", help="HTML file to write (default: DIR/report.html)."),
) -> None:
    """One self-contained HTML page for a result folder: summary, figures, tables, parameters."""
    from hmhs.app import report as body

    typer.echo(f"wrote {call(body.write_report, folder, out)}")


# --- SUMO (hmhs.integrations.sumo, extra hmhs[sumo]): bodies in hmhs.app.sumo ----------------

# \\[: not rich markup
sumo_app = typer.Typer(help="The hmhs supervisor in SUMO traffic (libsumo; pip install 'hmhs\\[sumo]').")
app.add_typer(sumo_app, name="sumo")


# a user's network (hmhs.integrations.sumo.scenario)
SumoNet = Annotated[str | None, typer.Option("--net", help="A SUMO network (.net.xml) instead of the "
                                            "shipped four-way junction.")]
SumoRoutes = Annotated[str | None, typer.Option("--routes", help="Route file (.rou.xml) with the vehicle "
                                               "types and optionally the foes' routes (default: the "
                                               "shipped types, foes from SUMO's junction foes).")]
SumoEgoRoute = Annotated[str | None, typer.Option("--ego-route", help="The ego's route, EDGE,EDGE,... "
                                                 "(default: through the connection with most foes).")]


@sumo_app.command("run")
def sumo_run(
    out: str = typer.Option("runs/sumo", "--out", help="Output folder (summary.json, figures)."),
    duration: float = typer.Option(30.0, "--duration", help="Simulated time, s."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Write summary.json only."),
    replay: str = typer.Option("", "--replay", help="SEED:CHUNK_SIZE:CHUNK:EPISODE: that episode of "
                               "'hmhs sumo evaluate --seed SEED --chunk-size CHUNK_SIZE' (default: "
                               "the shipped episode)."),
    position_error: PositionError = None,
    speed_error: SpeedError = None,
    measurement_delay: MeasurementDelay = None,
    actuation_delay: ActuationDelay = None,
    error_policy: ErrorPolicy = None,
    ignore_errors: IgnoreErrors = False,
    net: SumoNet = None,
    routes: SumoRoutes = None,
    ego_route: SumoEgoRoute = None,
) -> None:
    """One SUMO episode of the four-way junction (or of --net): hmhs, mode-unaware and no
    supervisor (with reading errors also hmhs ignoring them, docs/sumo.md)."""
    from hmhs.app import sumo as body

    measurement = _measurement(position_error, speed_error, measurement_delay, actuation_delay,
                               error_policy, ignore_errors)
    typer.echo(call(body.run, out=out, duration=duration, figures=not no_figures, replay=replay or None,
                    measurement=measurement, net=net, routes=routes, ego_route=ego_route))


@sumo_app.command("evaluate")
def sumo_evaluate(
    episodes: int = typer.Option(2000, "--episodes", help="Episodes of random traffic."),
    workers: int = typer.Option(0, "--workers", help="LocalCluster of N process workers (0: in process)."),
    out: str = typer.Option("runs/sumo/evaluate", "--out", help="Folder for metrics.json and a figure."),
    seed: int = typer.Option(0, "--seed", help="Campaign seed (chunk seeds derive from it)."),
    chunk_size: int = typer.Option(50, "--chunk-size", help="Episodes per chunk."),
    duration: float = typer.Option(30.0, "--duration", help="Simulated time per episode, s."),
    no_progress: bool = typer.Option(False, "--no-progress", help="Hide the progress bar."),
    resume: bool = typer.Option(False, "--resume", help="Continue the campaign stored in OUT/chunks."),
    supervisors: str = typer.Option(
        None, "--supervisors",
        help="Comma-separated supervisors to compare. Exact readings: hmhs, unaware, none, hmhs-no-monitor, "
             "rss (the rss extra) (default: the first three); with reading errors: hmhs, unaware, "
             "hmhs-ignore-errors, none."),
    position_error: PositionError = None,
    speed_error: SpeedError = None,
    measurement_delay: MeasurementDelay = None,
    actuation_delay: ActuationDelay = None,
    error_policy: ErrorPolicy = None,
    ignore_errors: IgnoreErrors = False,
    net: SumoNet = None,
    routes: SumoRoutes = None,
    ego_route: SumoEgoRoute = None,
) -> None:
    """Campaign in SUMO: collisions (SUMO's), overrides, crossing time, model violations."""
    from hmhs.app import sumo as body

    measurement = _measurement(position_error, speed_error, measurement_delay, actuation_delay,
                               error_policy, ignore_errors)
    typer.echo(call(body.evaluate, episodes=episodes, workers=workers, out=out, seed=seed,
                    chunk_size=chunk_size, duration=duration, progress=not no_progress, resume=resume,
                    measurement=measurement, supervisors=supervisors, net=net, routes=routes,
                    ego_route=ego_route))


# --- CommonRoad (hmhs.integrations.commonroad, extra hmhs[commonroad]): bodies in hmhs.app.commonroad --

commonroad_app = typer.Typer(help="Recorded traffic on real maps: CommonRoad scenarios, take-over log replay "
                                  "(pip install 'hmhs\\[commonroad]').")
app.add_typer(commonroad_app, name="commonroad")


@commonroad_app.command("run")
def commonroad_run(
    scenario: str = typer.Argument(..., help="A CommonRoad scenario file (XML)."),
    out: str = typer.Option("runs/commonroad", "--out", help="Output folder (summary.json, takeover.png)."),
    ego: int = typer.Option(None, "--ego", help="Id of the recorded car to take over (default: the first "
                                                "candidate)."),
    bands: str = typer.Option("fitted", "--bands",
                              help="Driver bands: fitted (from the recording) or paper."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Skip the figure."),
    problem: bool = typer.Option(False, "--problem",
                                 help="Drive the scenario's planning problem instead (its initial state, "
                                      "its lanelet route to the goal)."),
) -> None:
    """One take-over episode: a recorded car becomes the supervised ego, the others replay."""
    from hmhs.app import commonroad as body

    typer.echo(call(body.run, scenario, out=out, ego=ego, bands=bands, figures=not no_figures,
                    problem=problem))


@commonroad_app.command("evaluate")
def commonroad_evaluate(
    scenarios: Annotated[list[str], typer.Argument(help="Scenario files or folders of *.xml.")],
    out: str = typer.Option("runs/commonroad/evaluate", "--out", help="Folder for metrics, bands, table."),
    workers: int = typer.Option(0, "--workers", help="LocalCluster of N process workers (0: in process)."),
    chunk_size: int = typer.Option(10, "--chunk-size", help="Episodes per chunk."),
    no_progress: bool = typer.Option(False, "--no-progress", help="Hide the progress bar."),
    resume: bool = typer.Option(False, "--resume", help="Continue the campaign stored in OUT/chunks."),
    supervisors: str = typer.Option(None, "--supervisors",
                                    help="Comma-separated: hmhs-fitted, hmhs-paper, none, "
                                         "hmhs-fitted-unaware (default: the first three)."),
) -> None:
    """Every recorded car that crosses a conflict zone taken over once; bands fitted and the paper's."""
    from hmhs.app import commonroad as body

    typer.echo(call(body.evaluate, scenarios, out=out, workers=workers, chunk_size=chunk_size,
                    progress=not no_progress, resume=resume, supervisors=supervisors))


@commonroad_app.command("import")
def commonroad_import(
    scenario: str = typer.Argument(..., help="A CommonRoad scenario file (XML)."),
    out: str = typer.Option(..., "--out", help="Scene file (TOML) to write."),
    ego: int = typer.Option(None, "--ego", help="Id of the recorded car that becomes the ego."),
    force: bool = typer.Option(False, "--force", help="Replace an existing file."),
) -> None:
    """A scene file of the real map with simulated drivers, for run/evaluate/check --config."""
    from hmhs.app import commonroad as body

    typer.echo(call(body.import_scene, scenario, out=out, ego=ego, force=force))


# --- Gymnasium safety shield (hmhs[gym]; body in hmhs.app.shield) ----------------------------

shield_app = typer.Typer(help="The Gymnasium / highway-env safety shield (pip install 'hmhs\\[gym]').")
app.add_typer(shield_app, name="shield")


@shield_app.command("evaluate")
def shield_evaluate(
    episodes: int = typer.Option(1000, "--episodes", help="Episodes per (policy, shield) variant."),
    workers: int = typer.Option(0, "--workers", help="Start a LocalCluster of N workers (0: in process)."),
    out: str = typer.Option(..., "--out", help="Folder for metrics.json, summary.md, episodes, figures."),
    seed: int = typer.Option(0, "--seed", help="Seed (chunk seeds derive from it)."),
    chunk_size: int = typer.Option(25, "--chunk-size", help="Episodes per chunk."),
    env_id: str = typer.Option("intersection-v2", "--env",
                               help="intersection-v0, -v1 (longitudinal continuous) or -v2."),
    variants: str = typer.Option("none,worst-case,estimator,oracle", "--variants",
                                 help="Comma-separated: none, worst-case, estimator, oracle, rss (docs)."),
    no_render: bool = typer.Option(False, "--no-render", help="Skip the rendered episode."),
    no_progress: bool = typer.Option(False, "--no-progress", help="Hide the progress bar."),
) -> None:
    """Random and aggressive policies unshielded and under each shield variant, on the same seeds."""
    from hmhs.app import shield as body

    m = call(body.evaluate, episodes, workers=workers, out=out, seed=seed, chunk_size=chunk_size,
             env_id=env_id, variants=tuple(v.strip() for v in variants.split(",")),
             render=not no_render, progress=not no_progress)
    typer.echo(body.summary_table(m))


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def show_warning_as_note(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                         file: Any = None, line: str | None = None) -> None:
    """Warnings raised by hmhs itself reach a command's user as one ``note:`` line (no source
    path, no code line); other packages' warnings keep Python's format."""
    if getattr(category, "__module__", "").startswith("hmhs"):
        print(f"note: {_one_line(str(message))}", file=sys.stderr)
    else:
        _show_warning(message, category, filename, lineno, file, line)


_show_warning = warnings.showwarning


def as_typed(message: str, argv: list[str]) -> str:
    """``message`` with its leading field named as the user typed it on the command line.

    Library errors name their own fields (``chunk_size: ...``, ``dir: ...``); where the command
    of ``argv`` has a parameter of that name, the message names its flag or argument instead
    (``--chunk-size: ...``, ``DIR: ...``), and a flag the user did not give is marked as the
    default, so the line says what to change.

    Examples
    --------
    >>> as_typed("chunk_size: must be a positive integer (got 0)", ["evaluate", "intersection"])
    '--chunk-size (default): must be a positive integer (got 0)'
    >>> as_typed("window: must be a positive multiple of dt", ["run", "intersection", "--window", "1"])
    '--window: must be a positive multiple of dt'
    """
    field, sep, rest = message.partition(": ")
    if not sep or not field.replace("_", "").isalnum():
        return message
    cmd: Any = typer.main.get_command(app)
    args = list(argv)
    while hasattr(cmd, "commands") and args and args[0] in cmd.commands:
        cmd = cmd.commands[args.pop(0)]
    for param in getattr(cmd, "params", ()):
        if param.name != field:
            continue
        opts = [o for o in getattr(param, "opts", ()) if o.startswith("--")]
        if not opts:  # an argument
            return f"{getattr(param, 'metavar', None) or param.name.upper()}: {rest}"
        given = any(a == o or a.startswith(o + "=") for a in argv for o in opts)
        return f"{opts[0]}{'' if given else ' (default)'}: {rest}"
    return message


def main() -> None:
    """Entry point of the ``hmhs`` console script."""
    warnings.showwarning = show_warning_as_note
    try:
        code = app(standalone_mode=False)
    except HmhsError as exc:
        print(f"error: {as_typed(_one_line(exc), sys.argv[1:])}", file=sys.stderr)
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
