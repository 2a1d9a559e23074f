"""Bodies of ``hmhs run intersection`` and ``hmhs run --config FILE``: runs, summary.json, figures.

Each function validates its arguments, checks the output folder (:func:`hmhs.app.output.output_folder`),
then simulates (``hmhs.simulate``), writes ``summary.json`` and the figures (``hmhs.plot``) and
returns what the CLI prints.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from io import StringIO
from pathlib import Path
from typing import Any

from hmhs.app import limits
from hmhs.app.output import output_folder, save_figure
from hmhs.app.runs import record_run, recorded
from hmhs.errors import ConfigError, field_error


def _fmt(v: object) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _measured_summary(ix: Any, p: Any, sc: Any, measurement: Any, main: Any) -> dict[str, Any]:
    """The measurement setting, the robust run's box feasibility and monitor record, and the same
    errors ignored by the supervisor and estimator (the negative control, docs/noise.md)."""
    import dataclasses

    from hmhs.simulate import simulate

    s = main.sensing
    out: dict[str, Any] = {**measurement.to_dict(),
                           "initially_infeasible": bool(s["initial_infeasible"][0]),
                           "infeasible_steps_seen": bool(s["infeasible"][0])}
    if measurement.envelope is not None:  # vehicle 2's model monitor (the one agent)
        count = int(s["violation_count"][0, 0])
        out["monitor"] = {"violated": count > 0, "count": count,
                          "first_time": float(s["first_violation_time"][0, 0]) if count else None,
                          "records": [{k: v for k, v in r.items() if k != "agent"}
                                      for r in s["violations"]][:50]}
    if measurement.robust:
        naive = dataclasses.replace(measurement, robust=False)
        r = simulate(ix.closed_loop(p, measurement=naive), sc).summary()
        out["errors_ignored"] = {k: r[k] for k in ("collision", "collision_time", "min_separation",
                                                   "overrides")}
    return out


@recorded("run intersection")
def run_intersection(
    out: str = "runs/intersection",
    seed: int = 0,
    duration: float | None = None,
    overrides: Mapping[str, float] | None = None,
    figures: bool = True,
    measurement: Any = None,
) -> str:
    """Body of ``hmhs run intersection``: three runs, ``summary.json``, figures; returns a report.

    The default scenario (``hmhs.examples.intersection.default_scenario``) is run with the
    supervisor and the estimator (the main run), without the supervisor (is the conflict real?)
    and with the supervisor but the estimate frozen at {a, b, c} (what does the estimator buy?).
    ``summary.json`` holds the main run's summary (``collision``, ``overrides``, ``steps``,
    ``estimate_switch_times``, ``min_separation``, ...), the parameters, the seed, the scenario
    and the two comparison runs.

    Raises
    ------
    ConfigError
        Bad ``seed``, ``duration`` or output folder (before any simulation). ModelError: bad
        parameter overrides.
    """
    from rich.console import Console
    from rich.table import Table

    from hmhs.app.campaign_report import write_json
    from hmhs.examples import intersection as ix
    from hmhs.simulate import simulate

    duration = ix.DEFAULT_DURATION if duration is None else duration
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise field_error(ConfigError, "--seed", "must be a nonnegative integer", seed)
    p = ix.IntersectionParams().with_overrides(**dict(overrides or {}))
    if not (math.isfinite(duration) and duration >= p.dt):
        raise field_error(ConfigError, "--duration", f"must be finite and >= dt = {p.dt!r}", duration)
    limits.check_run_memory("--duration", limits.check_steps("--duration", duration, p.dt), 4, 3)
    limits.check_delays(measurement, p.dt)
    folder = output_folder(out)
    record_run(folder, {"params": p, "duration": duration, "seed": seed}, seeds={"disturbance": seed})

    sc = ix.default_scenario(duration, seed)
    main = simulate(ix.closed_loop(p, measurement=measurement), sc)
    alone = simulate(ix.closed_loop(p, supervised=False), sc)
    frozen = simulate(ix.closed_loop(p, estimation=False), sc)

    summary = main.summary()
    summary["initially_safe"] = bool(summary["initially_safe"])
    summary["params"] = p.to_dict()
    if measurement is not None:
        summary["measurement"] = _measured_summary(ix, p, sc, measurement, main)
    summary["scenario"] = {
        "initial_state": list(ix.DEFAULT_INITIAL_STATE),
        "switch_times": {"a->c": ix.DEFAULT_SWITCH_TIMES[0], "c->b": ix.DEFAULT_SWITCH_TIMES[1]},
        "desired_input": ix.DEFAULT_DESIRED_INPUT,
        "disturbance": "uniform on [-d_bar, d_bar], per step",
        "duration": float(duration),
    }
    a, f = alone.summary(), frozen.summary()
    summary["without_supervisor"] = {
        k: a[k] for k in ("collision", "collision_time", "min_separation", "conflict_times")
    }
    summary["without_supervisor"]["near_miss_margin"] = ix.NEAR_MISS_MARGIN
    summary["without_estimator"] = {
        k: f[k] for k in ("collision", "overrides", "min_separation", "conflict_times")
    }
    written: list[Path] = []
    if figures:
        written = _run_figures(
            folder, main, ix.closed_loop(p).capture,
            [("timeline.png", main, "supervisor + estimator"),
             ("timeline_no_supervisor.png", alone, "no supervisor"),
             ("timeline_no_estimator.png", frozen, "supervisor, estimate frozen at {a,b,c}")],
            roadmap=ix.roadmap(p),
        )
    summary["figures"] = [w.name for w in written]
    target = write_json(folder / "summary.json", summary)

    table = Table(title=f"intersection (Sec. VIII), seed {seed}, {summary['steps']} steps of {p.dt} s")
    for col in ("run", "collision", "overrides", "min sep (m)", "vehicle 1 in/out (s)",
                "vehicle 2 in/out (s)"):
        table.add_column(col)
    for name, s in (("supervisor + estimator", summary), ("no supervisor", a),
                    ("estimate frozen {a,b,c}", f)):
        ct = s["conflict_times"]
        table.add_row(name, _fmt(s["collision"]), _fmt(s["overrides"]), _fmt(s["min_separation"]),
                      _fmt(ct["vehicle1"]), _fmt(ct["vehicle2"]))
    buf = StringIO()
    console = Console(file=buf, width=120)
    console.print(table)
    est = ", ".join(f"{k} at {_fmt(v)} s" for k, v in summary["estimate_switch_times"].items())
    console.print(f"estimate: {est}")
    if "measurement" in summary:
        m = summary["measurement"]
        line = (f"measurement: {m['position_error']} m / {m['speed_error']} m/s, delays "
                f"{m['measurement_delay']} s + {m['actuation_delay']} s, {m['error_policy']} errors"
                f"{'' if m['robust'] else ', IGNORED by supervisor and estimator'}")
        if "errors_ignored" in m:
            line += f"; the same errors ignored: collision {m['errors_ignored']['collision']}"
        console.print(line)
        if m["initially_infeasible"]:
            console.print("warning: initially infeasible: no input is safe for every state "
                          "consistent with the first readings (the box of possible states meets "
                          "the capture set), so the safety guarantee does not cover this run "
                          "(docs/noise.md); start farther from the conflict or with smaller errors")
    console.print("min sep: the smallest distance of (p1, p2) to the conflict box, max(d1, d2) "
                  "with d_i the distance of vehicle i outside its zone; negative: both inside at once "
                  "(a collision)")
    console.print(f"wrote {target}" + (f" and {len(written)} figures" if written else ""))
    return buf.getvalue().rstrip()


def _run_figures(folder: Path, main: Any, capture: Any, timelines: list[tuple[str, Any, str]],
                 extent: tuple[float, float, float, float] | None = None,
                 roadmap: Any = None) -> list[Path]:
    """Snapshots (capture-set slices and, with a ``roadmap``, the top-down view, at the same
    instants) of the main run and one timeline per run (``hmhs.plot``); the written paths."""
    from hmhs.plot import default_instants, plot_snapshots, plot_timeline, plot_topdown

    ks = default_instants(main)
    written = [save_figure(plot_snapshots(main, capture, instants=ks, extent=extent),
                           folder / "snapshots.png")]
    if roadmap is not None:
        written.append(save_figure(plot_topdown(main, roadmap, instants=ks,
                                                title="top-down view at the snapshot times"),
                                   folder / "topdown.png"))
    for name, result, title in timelines:
        written.append(save_figure(plot_timeline(result, title=title), folder / name))
    return written


@recorded("run --config")
def run_config(
    path: str,
    out: str | None = None,
    *,
    seed: int | None = None,
    duration: float | None = None,
    supervised: bool | None = None,
    figures: bool = True,
) -> str:
    """Body of ``hmhs run --config FILE``: the file's run and a run without the supervisor.

    Writes ``summary.json`` (the main run's summary, as ``hmhs run intersection`` writes it, plus
    ``scenario_file`` and ``without_supervisor``) and, with ``figures``, Fig. 3-style snapshots and
    timelines to ``out`` (default ``runs/<name>``). Returns the line the CLI prints.
    """
    from hmhs import config
    from hmhs.app.campaign_report import write_json

    model = config.load(path)
    if not isinstance(model, config.ScenarioModel):  # a scene file of N agents
        if supervised is False:
            raise field_error(ConfigError, "--no-supervisor", "is not available for scene files "
                              "(the run always includes the unsupervised comparison)")
        return run_scene(model, out, seed=seed, duration=duration, figures=figures)
    scenario = model.scenario(duration=duration, seed=seed)  # validates the overrides
    option = "--duration" if duration is not None else "run.duration"
    limits.check_run_memory(option, limits.check_steps(option, scenario.duration, model.dt), 4, 2)
    limits.check_delays(model.measurement, model.dt, "measurement.")
    folder = output_folder(Path("runs") / model.name if out is None else out)
    record_run(folder, {"config": str(path), "scenario": model.name, "duration": duration, "seed": seed,
                        "supervised": supervised, "file_text": Path(path).read_text(encoding="utf-8")},
               seeds={"disturbance": seed}, source=model.source)

    from hmhs.simulate import simulate

    main = simulate(model.closed_loop(supervised=supervised), scenario)
    alone = simulate(model.closed_loop(supervised=False), scenario)
    for res in (main, alone):
        res.extra["agent_names"] = model.agent_names  # the file's names in the figures
    summary = main.summary()
    summary["initially_safe"] = bool(summary["initially_safe"])
    summary["scenario_file"] = {"name": model.name, "config": model.source}
    a = alone.summary()
    summary["without_supervisor"] = {
        k: a[k] for k in ("collision", "collision_time", "min_separation") if k in a
    }
    written: list[Path] = []
    if figures:
        # window: from the start positions to past the conflict box, at the file's scale
        x0 = model.spec.run.initial_state
        (l1, h1), (l2, h2) = model.game.conflict1, model.game.conflict2
        lo1, lo2 = min(x0[0], l1), min(x0[2], l2)
        m1, m2 = 0.15 * (h1 - lo1), 0.15 * (h2 - lo2)
        # each axis at its own scale (a 10 m crosswalk beside a 100 m road); the panels use equal
        # axes only when the two spans are alike (hmhs.plot.plot_snapshots)
        extent = (lo1 - m1, h1 + m1, lo2 - m2, h2 + m2)
        written = _run_figures(
            folder, main, model.capture_sets(),
            [("timeline.png", main, model.name),
             ("timeline_no_supervisor.png", alone, f"{model.name}: no supervisor")],
            extent=extent,
        )
    summary["figures"] = [w.name for w in written]
    target = write_json(folder / "summary.json", summary)
    return (
        f"{model.name}: {'COLLISION' if summary['collision'] else 'no collision'}, "
        f"{summary['overrides']} overrides, min separation {summary['min_separation']:.3f} m "
        f"(distance of the two vehicles to the conflict box; < 0: both inside, a collision) "
        f"(without supervisor: {'collision' if a['collision'] else 'no collision'}, "
        f"{a['min_separation']:.3f} m); wrote {target}"
    )


@recorded("run four-way")
def run_four_way(out: str = "runs/four-way", seed: int = 0, duration: float | None = None,
                 figures: bool = True) -> str:
    """Body of ``hmhs run four-way``: :func:`run_scene` on the shipped ``four-way.toml`` with the
    junction's top-down geometry (``hmhs.examples.four_way``)."""
    from hmhs.examples import four_way as fw

    return run_scene(fw.model(), out, seed=seed, duration=duration, figures=figures,
                     roadmap=fw.roadmap())


def run_scene(model: Any, out: str | None = None, *, seed: int | None = None,
              duration: float | None = None, figures: bool = True, roadmap: Any = None) -> str:
    """A scene file's run (N agents) supervised with the estimators, without the supervisor and
    with the estimates frozen: ``summary.json``, the timelines and, with a ``roadmap``, the
    top-down view at the snapshot times. Returns the report."""
    from rich.console import Console
    from rich.table import Table

    from hmhs.app.campaign_report import write_json
    from hmhs.simulate import simulate_scene

    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise field_error(ConfigError, "--seed", "must be a nonnegative integer", seed)
    if duration is not None and not (isinstance(duration, int | float) and math.isfinite(duration)):
        raise field_error(ConfigError, "--duration", "must be a finite number", duration)
    sc = model.scenario(duration=duration, seed=seed)  # validates the overrides
    scene = model.scene
    option = "--duration" if duration is not None else "run.duration"
    limits.check_run_memory(option, limits.check_steps(option, float(sc.duration), model.dt),
                            2 * scene.n_agents + 2, 3)
    folder = output_folder(Path("runs") / model.name if out is None else out)
    text = Path(model.source).read_text(encoding="utf-8") if model.source else None
    record_run(folder, {"config": model.source, "scene": model.name, "duration": sc.duration,
                        "seed": sc.seed, "file_text": text},
               seeds={"disturbance": sc.seed}, source=model.source)
    runs = {
        "supervisor + estimators": simulate_scene(scene.closed_loop(), sc),
        "no supervisor": simulate_scene(scene.closed_loop(supervised=False), sc),
        "estimates frozen": simulate_scene(scene.closed_loop(estimation=False), sc),
    }
    for r in runs.values():
        r.extra["ego_name"] = model.spec.ego.name
    main = runs["supervisor + estimators"]
    summary = main.summary()
    summary["initially_safe"] = bool(summary["initially_safe"])
    summary["scene"] = {"name": model.name, "config": model.source,
                        "agents": [a.name for a in scene.agents],
                        "zones": [{"agent": scene.agents[i].name, "ego": list(z.ego),
                                   "agent_interval": list(z.agent)} for i, z in scene.zones]}
    for key, name in (("without_supervisor", "no supervisor"), ("without_estimator", "estimates frozen")):
        s = runs[name].summary()
        summary[key] = {k: s[k] for k in ("collision", "collision_time", "overrides", "min_separation")
                        if k in s}
    written: list[Path] = []
    if figures:
        from hmhs.plot import default_instants, plot_timeline, plot_topdown

        if roadmap is not None:
            ks = default_instants(main)
            fig = plot_topdown(main, roadmap, instants=ks,
                               title=f"{model.name}: top-down view at the snapshot times")
            written.append(save_figure(fig, folder / "topdown.png"))
        for fname, name in (("timeline.png", "supervisor + estimators"),
                            ("timeline_no_supervisor.png", "no supervisor"),
                            ("timeline_no_estimator.png", "estimates frozen")):
            written.append(save_figure(plot_timeline(runs[name], title=f"{model.name}, {name}"),
                                       folder / fname))
    summary["figures"] = [w.name for w in written]
    target = write_json(folder / "summary.json", summary)
    table = Table(title=f"{model.name} ({scene.n_agents} agents), seed {summary['seed']}, "
                        f"{summary['steps']} steps of {scene.dt} s")
    for col in ("run", "collision", "overrides", "min sep (m)"):
        table.add_column(col)
    for name, r in runs.items():
        table.add_row(name, _fmt(bool(r.collision[0])), _fmt(int(r.overrides[0])),
                      _fmt(float(r.min_separation[0])))
    buf = StringIO()
    console = Console(file=buf, width=120)
    console.print(table)
    console.print(f"wrote {target}" + (f" and {len(written)} figures" if written else ""))
    return buf.getvalue().rstrip()
