"""Bodies of ``hmhs commonroad run``, ``evaluate`` and ``import``: recorded CommonRoad scenarios.

Each checks its arguments and the output folder before any work, calls
``hmhs.integrations.commonroad`` and prints, writes files and figures.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

from hmhs.app.output import json_text, output_folder, save_figure, write_file
from hmhs.app.runs import open_chunks, record_run, recorded
from hmhs.errors import ConfigError, field_error

#: At most this many scenario files in one campaign.
MAX_FILES: int = 1000


def _require() -> None:
    try:
        import commonroad  # noqa: F401
    except ImportError:
        raise field_error(ConfigError, "commonroad", "commonroad-io not installed "
                          "(pip install 'hmhs[commonroad]')", None) from None


def _choose_ego(cands: list, ego: int | None, none_means: str) -> int:
    """The recorded car to take over: ``--ego`` if it is a candidate, else the first candidate."""
    if not cands:
        raise ConfigError("SCENARIO: no recorded vehicle crosses a conflict zone with another one "
                          f"({none_means})")
    if ego is None:
        return cands[0]
    if ego not in cands:
        raise field_error(ConfigError, "--ego", f"must be one of the take-over candidates {cands[:20]}"
                          + (" ..." if len(cands) > 20 else ""), ego)
    return ego


def _files(paths: list[str], option: str = "SCENARIOS") -> list[str]:
    """The scenario files named by ``paths`` (files, or folders: their ``*.xml``), sorted per folder."""
    if not paths:
        raise ConfigError(f"{option}: name at least one scenario file or folder")
    out: list[str] = []
    for p in paths:
        q = Path(p)
        if q.is_dir():
            found = sorted(str(x) for x in q.glob("*.xml") if x.is_file())
            if not found:
                raise ConfigError(f"{option}: folder {str(q)!r} holds no .xml scenario")
            out += found
        elif q.is_file():
            out.append(str(q))
        else:
            raise ConfigError(f"{option}: {str(q)!r} is not a file or folder")
    if len(out) > MAX_FILES:
        raise ConfigError(f"{option}: {len(out)} files, over the cap of {MAX_FILES}")
    return [str(Path(f).resolve()) for f in out]


def _bands(name: str, scenario: Any) -> Any:
    from hmhs.integrations.commonroad.bands import accelerations, fit_bands, fit_window
    from hmhs.integrations.commonroad.model import PAPER_BANDS

    if name == "paper":
        return PAPER_BANDS
    if name == "fitted":
        return fit_window(scenario, fit_bands(accelerations(scenario)))[0]
    raise field_error(ConfigError, "--bands", "must be 'fitted' or 'paper'", name)


@recorded("commonroad run", interruptible=False)
def run(scenario: str, out: str = "runs/commonroad", ego: int | None = None, bands: str = "fitted",
        figures: bool = True, problem: bool = False) -> str:
    """Body of ``hmhs commonroad run``: one take-over episode (default: the first candidate), or
    with ``problem`` the scenario's planning problem, its summary and a figure on the map."""
    from hmhs.integrations.commonroad.figures import takeover_figure
    from hmhs.integrations.commonroad.reader import load
    from hmhs.integrations.commonroad.replay import (
        prepare,
        run_problem,
        run_takeover,
        takeover_candidates,
        with_problem,
    )

    if bands not in ("fitted", "paper"):
        raise field_error(ConfigError, "--bands", "must be 'fitted' or 'paper'", bands)
    _require()
    folder = output_folder(out)
    sc = load(scenario, name="SCENARIO")
    rec = prepare(sc)
    cands = takeover_candidates(rec)
    if problem:
        if ego is not None:
            raise ConfigError("--ego: not with --problem (the planning problem defines the ego)")
        if not sc.problems:
            raise ConfigError("SCENARIO: holds no planning problem (--problem)")
        with_problem(rec, sc.problems[0])  # route checked before any episode runs
    else:
        ego = _choose_ego(cands, ego, "nothing to take over")
    b = _bands(bands, sc)
    record_run(folder, {"scenario": scenario, "ego": ego, "bands": bands, "problem": problem})
    if problem:
        runs = {name: run_problem(rec, sc.problems[0], supervisor=name, bands=b, record=True)
                for name in ("hmhs", "none")}
        fig_rec = with_problem(rec, sc.problems[0])[0]
    else:
        runs = {name: run_takeover(rec, ego, supervisor=name, bands=b, record=True)
                for name in ("hmhs", "none")}
        fig_rec = rec
    summary = {name: {"collision": e.collision, "collision_class": e.collision_class,
                      "collision_with": e.collision_with, "completed": e.completed, "time": e.time,
                      "recorded_time": e.recorded_time, "time_lost": e.time_lost,
                      "overridden_steps": e.overrides, "steps": e.steps, "agents": e.agents,
                      "flagged_agents": e.flagged_agents} for name, e in runs.items()}
    summary["scenario"] = sc.name
    summary["ego"] = "planning problem" if problem else int(ego)
    summary["bands"] = {"name": b.name, "beta": list(b.beta), "d_bar": b.d_bar, "window": b.window,
                        "thresholds": list(b.thresholds), "envelope": list(b.envelope)}
    write_file(folder / "summary.json", json_text(summary) + "\n")  # NaN -> null, as every result file
    written = ["summary.json"]
    if figures:
        title = f"{sc.name}: planning problem {sc.problems[0].id}" if problem else None
        save_figure(takeover_figure(fig_rec, runs["hmhs"], title=title), folder / "takeover.png")
        written.append("takeover.png")
    who = f"planning problem {sc.problems[0].id}" if problem else f"recorded car {ego} taken over"
    lines = [f"{sc.name}: {who} ({len(cands)} take-over candidates), {b.name} bands"]
    for name, e in runs.items():
        hit = "none" if not e.collision else f"{e.collision_class} (obstacle {e.collision_with})"
        t = "-" if e.time is None else f"{e.time:.1f} s (recorded {e.recorded_time:.1f} s)"
        if e.time is not None and not math.isfinite(e.recorded_time):
            t = f"{e.time:.1f} s (no recorded driver)"
        lines.append(f"  {name:5s} collision: {hit}; completed: {t}; overridden steps: "
                     f"{e.overrides}/{e.steps}")
    lines.append(f"  wrote {', '.join(written)}, provenance.json in {folder}")
    return "\n".join(lines)


@recorded("commonroad evaluate")
def evaluate(paths: list[str], out: str = "runs/commonroad/evaluate", workers: int = 0, chunk_size: int = 10,
             progress: bool = True, resume: bool = False, supervisors: str | None = None) -> str:
    """Body of ``hmhs commonroad evaluate``: every take-over of every file, on the campaign's
    chunks and store (``--resume``); ``metrics.json``, ``bands.json``, ``table.md``."""
    from hmhs.app.campaign_report import write_json
    from hmhs.campaign.runner import execute
    from hmhs.integrations.commonroad.bands import (
        accelerations,
        check_drivers,
        coverage,
        fit_bands,
        fit_window,
    )
    from hmhs.integrations.commonroad.campaign import (
        CommonRoadCampaignSpec,
        campaign_metrics,
        candidates,
        file_digest,
        run_chunk,
    )
    from hmhs.integrations.commonroad.model import PAPER_BANDS
    from hmhs.integrations.commonroad.reader import load

    for name, v, low in (("--workers", workers, 0), ("--chunk-size", chunk_size, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise field_error(ConfigError, name, f"must be an integer >= {low}", v)
    extra = {} if supervisors is None else {"supervisors": tuple(
        dict.fromkeys(s.strip() for s in str(supervisors).split(",") if s.strip()))}
    from hmhs.integrations.commonroad.campaign import SUPERVISORS

    if supervisors is not None and (not extra["supervisors"]
                                    or any(s not in SUPERVISORS for s in extra["supervisors"])):
        raise field_error(ConfigError, "--supervisors", f"must be names from {list(SUPERVISORS)}",
                          supervisors)
    _require()
    files = _files(paths)
    folder = output_folder(out)
    digests = tuple(file_digest(f) for f in files)
    todo = candidates(tuple(files), digests)
    if not todo:
        raise ConfigError("SCENARIOS: no recorded vehicle crosses a conflict zone (nothing to take over)")
    spec = CommonRoadCampaignSpec(files=tuple(files), digests=digests, episodes=len(todo),
                                  chunk_size=chunk_size, **extra)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    store = open_chunks(folder, spec, kind="commonroad-evaluate", chunks=spec.chunks, resume=resume)
    rec = record_run(folder, spec, resume=resume, execution={"workers": workers, "resume": resume})
    with store as st:
        chunks = execute(run_chunk, spec, spec.chunks, workers=workers, progress=progress,
                         label="take-over chunks", store=st)
        st.mark_complete()
    metrics = campaign_metrics(spec, chunks)
    metrics["planning_problems"] = _problems(files)
    band_rows = []
    for i, f in enumerate(files):
        sc = load(f)
        acc = accelerations(sc)
        fitted, windows = fit_window(sc, fit_bands(acc))
        for b in (fitted, PAPER_BANDS):
            band_rows.append({"file": i, "scenario": sc.name, "bands": b.name, "beta": list(b.beta),
                              "d_bar": b.d_bar, "window": b.window, "thresholds": list(b.thresholds),
                              "envelope": list(b.envelope), "coverage": coverage(acc, b),
                              "drivers": check_drivers(sc, b),
                              "window_candidates": windows if b is fitted else None})
    wall = time.perf_counter() - t0
    metrics.update(wall_seconds=wall, workers=workers, load_average_before=list(load0),
                   load_average_after=list(os.getloadavg()))
    write_json(folder / "metrics.json", metrics)
    write_json(folder / "bands.json", {"rows": band_rows})
    table = _table(metrics, band_rows, files) + _problem_table(metrics["planning_problems"])
    write_file(folder / "table.md", table)
    rec["outputs"] = ["metrics.json", "bands.json", "table.md", "chunks/"]
    return (f"CommonRoad take-over campaign: {len(todo)} episodes from {len(files)} files, "
            f"{workers} workers, "
            f"{wall:.0f} s (load {load0[0]:.1f}); results in {folder}\n" + table)


def _problems(files: list[str]) -> list[dict[str, Any]]:
    """The planning-problem episode of every file with a problem, for each supervisor."""
    from hmhs.integrations.commonroad.bands import accelerations, fit_bands, fit_window
    from hmhs.integrations.commonroad.model import PAPER_BANDS
    from hmhs.integrations.commonroad.reader import load
    from hmhs.integrations.commonroad.replay import prepare, run_problem

    rows = []
    for i, f in enumerate(files):
        sc = load(f)
        if not sc.problems:
            continue
        rec = prepare(sc)
        fitted = fit_window(sc, fit_bands(accelerations(sc)))[0]
        for name, b, sup in (("hmhs-fitted", fitted, "hmhs"), ("hmhs-paper", PAPER_BANDS, "hmhs"),
                             ("none", PAPER_BANDS, "none")):
            try:
                e = run_problem(rec, sc.problems[0], supervisor=sup, bands=b)
            except ConfigError as exc:  # no route: reported, the campaign goes on
                rows.append({"file": i, "supervisor": name, "error": str(exc)})
                continue
            lost = e.time_lost
            rows.append({"file": i, "scenario": sc.name, "problem": sc.problems[0].id, "supervisor": name,
                         "collision": e.collision, "collision_class": e.collision_class,
                         "collision_with": e.collision_with, "completed": e.completed, "time": e.time,
                         "time_lost": None if lost is None or not math.isfinite(lost) else lost,
                         "overridden_steps": e.overrides, "steps": e.steps, "agents": e.agents})
    return rows


def _problem_table(rows: list[dict[str, Any]]) -> str:
    lines = ["", "| planning problem | supervisor | collision | completed | time (s) | time lost (s) | "
             "overridden steps |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| file {r['file']} | {r['supervisor']} | {r['error']} | | | | |")
            continue
        hit = "no" if not r["collision"] else f"{r['collision_class']} (obstacle {r['collision_with']})"
        t = "-" if r["time"] is None else f"{r['time']:.1f}"
        tl = "-" if r["time_lost"] is None else f"{r['time_lost']:+.1f}"
        lines.append(f"| {r['scenario']} #{r['problem']} | {r['supervisor']} | {hit} | "
                     f"{'yes' if r['completed'] else 'no'} | {t} | {tl} | "
                     f"{r['overridden_steps']}/{r['steps']} |")
    return "\n".join(lines) + "\n"


def _table(metrics: dict[str, Any], band_rows: list[dict[str, Any]], files: list[str]) -> str:
    from hmhs.integrations.commonroad.replay import CLASSES

    short = ["zone", "rear-end by follower", "ego into leader", "vehicle not modelled", "ped./cyclist"]
    lines = ["| recording | supervisor | episodes | collisions | " + " | ".join(short)
             + " | zone, hit car inside model | completed | overridden steps | time lost median (s) |",
             "|---|---|---|---|" + "---|" * len(short) + "---|---|---|---|"]
    for fi, f in enumerate(files):
        for name, m in metrics["supervisors"].items():
            t = m["per_file"][str(fi)]
            tl = "-" if t["time_lost_median"] is None else f"{t['time_lost_median']:+.1f}"
            lines.append(f"| {Path(f).stem} | {name} | {t['episodes']} | {t['collisions']} | "
                         + " | ".join(str(t["by_class"][c]) for c in CLASSES)
                         + f" | {t['zone_collisions_hit_inside_model']} | {t['completed']} | "
                         f"{100 * t['override_share']:.1f} % | {tl} |")
    lines += ["", "| recording | bands | β a, c, b | d̄ | T (s) | outside every band | "
              "a / c / b outside own band | "
              "vehicles flagged | monitor steps | Def. 10: labelled mode excluded (all steps) | "
              "(steps where the labels follow the chain) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in band_rows:
        c, d = r["coverage"], r["drivers"]
        own = " / ".join(f"{100 * c['per_mode'][q]['outside_own_band']:.1f}" for q in "acb")
        lines.append(
            f"| {Path(files[r['file']]).stem} | {r['bands']} | {', '.join(f'{b:.2f}' for b in r['beta'])} | "
            f"{r['d_bar']:.2f} | {r['window']:.1f} | {100 * c['outside_every_band']:.1f} % | {own} % | "
            f"{d['flagged_vehicles']}/{d['vehicles']} | {100 * d['violation_step_rate']:.1f} % | "
            f"{d['def10_excluded_steps']}/{d['def10_checked_steps']} | "
            f"{d['def10_chain_excluded_steps']}/{d['def10_chain_steps']} |")
    return "\n".join(lines) + "\n"


def import_scene(scenario: str, out: str, ego: int | None = None, force: bool = False) -> str:
    """Body of ``hmhs commonroad import``: a scene file (TOML) of the real map for every existing
    command: the ego is a recorded car that crosses conflict zones (default: the first candidate),
    its agents the recorded cars with zones with it (paths and zones from the map's recording,
    the paper's bands; simulated drivers replace the recorded ones)."""
    from hmhs.integrations.commonroad.reader import load
    from hmhs.integrations.commonroad.replay import prepare, takeover_candidates
    from hmhs.integrations.commonroad.scenefile import scene_toml

    _require()
    target = Path(out)
    if target.is_dir():
        raise ConfigError(f"--out: {out!r} is a folder; name the scene file to write")
    if os.path.lexists(target) and not force:
        raise ConfigError(f"--out: {out!r} exists; add --force to replace it")
    output_folder(target.parent if str(target.parent) else ".")
    sc = load(scenario, name="SCENARIO")
    rec = prepare(sc)
    cands = takeover_candidates(rec)
    ego = _choose_ego(cands, ego, "no scene to import")
    text = scene_toml(rec, ego)
    from hmhs import config

    try:
        config.loads(text, source=str(target))
    except ConfigError as exc:  # the generated file must load; if not, say why instead of writing it
        raise ConfigError(f"SCENARIO: the imported scene does not validate ({exc})") from None
    write_file(target, text)
    n = text.count("[[agents]]")
    return (f"wrote {target}: {sc.name}, ego = recorded car {ego}, {n} agent{'s' if n != 1 else ''} "
            f"(check: hmhs check {target})")
