"""Bodies of ``hmhs sumo run`` and ``hmhs sumo evaluate``: SUMO episodes, summary/metrics, figures.

Both check their arguments and the output folder before starting SUMO
(:func:`hmhs.app.output.output_folder`), then drive libsumo through
``hmhs.integrations.sumo`` and write ``summary.json`` / ``metrics.json`` and PNG figures.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import textwrap
import time
from typing import Any

import numpy as np

from hmhs.app.limits import check_delays
from hmhs.app.output import output_folder, save_figure, write_file
from hmhs.app.runs import open_chunks, record_run, recorded
from hmhs.errors import ConfigError, field_error

#: The episode of ``hmhs sumo run``: a driver who ignores the right of way arrives from the west
#: together with the ego (unsupervised they collide), a yielding driver from the east, a calm
#: left-turner from the north.
DEFAULT_EPISODE: dict[str, Any] = {
    "seed": 7, "ego_pos": 100.0, "ego_speed": 12.0,
    "foe_types": ("ignore_foe", "brisk_yield", "calm_yield"),
    "foe_pos": (97.0, 95.0, 150.0), "foe_speed": (13.0, 12.0, 6.0),
}
NAMES: tuple[str, ...] = ("ego (hmhs)", "foe1: cross W-E", "foe2: cross E-W", "foe3: left turn")
ESTIMATE_LABELS: tuple[str, ...] = ("{go, yield}", "{yield}", "{go}", "envelope (flagged)")


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise field_error(ConfigError, name, f"must be an integer >= {low}", value)
    return int(value)


#: The step of the SUMO junction (s): readings and delays are counted in it.
SUMO_DT = 0.1


def _check_duration(value: Any) -> float:
    try:
        d = float(value)
    except (TypeError, ValueError):
        raise field_error(ConfigError, "--duration", "must be a number of seconds", value) from None
    if not (math.isfinite(d) and 1.0 <= d <= 600.0):
        raise field_error(ConfigError, "--duration", "must be in [1, 600] s", value)
    return d


def _require_libsumo() -> None:
    try:
        import libsumo  # noqa: F401
        import sumolib  # noqa: F401
    except ImportError:
        raise field_error(ConfigError, "sumo", "libsumo/sumolib not installed (pip install 'hmhs[sumo]')",
                          None) from None


def _estimate_codes(record: Any, violations_mask: np.ndarray) -> np.ndarray:
    n = record.x.shape[1] // 2 - 1
    codes = np.zeros((len(record.u), n))
    for k, e in enumerate(record.estimate):
        if e is None:
            continue
        for i in range(n):
            s = frozenset(e[i])
            codes[k, i] = {frozenset({"go", "yield"}): 0, frozenset({"yield"}): 1,
                           frozenset({"go"}): 2}.get(s, 3)
    return codes


def _snapshot_times(record: Any, zones: Any) -> list[float]:
    p = record.x[:, 0]
    enter = np.flatnonzero(p >= min(z.ego[0] for z in zones))
    t_end = float(record.t[-1])
    t_in = float(record.t[enter[0]]) if enter.size else 0.6 * t_end
    if record.collision is not None:
        t_in = float(record.collision["time"])
    return sorted({0.0, max(0.0, t_in - 2.5), t_in, t_end})


def _names(setup: Any) -> tuple[str, ...]:
    """Vehicle names of a run: the shipped junction's, or ``fooN: route`` on a user's network."""
    if setup.scenario is None or setup.scenario.spawn is not None:
        return NAMES
    return ("ego (hmhs)", *(f"foe{i + 1}: {r.edges[0]}..{r.edges[-1]}"
                            for i, r in enumerate(setup.scenario.foes)))


def _summary(record: Any, setup: Any) -> dict[str, Any]:
    from hmhs.integrations.sumo.campaign import overshoot_stats
    from hmhs.integrations.sumo.supervision import violations

    NAMES = _names(setup)  # noqa: N806 - the module's names, or the network's
    v = violations(record, setup)
    n = len(setup.zones)
    switch: dict[str, float | None] = {}
    for i in range(len(setup.zones)):
        ks = [k for k, e in enumerate(record.estimate)
              if e is not None and frozenset(e[i]) != {"go", "yield"}]
        switch[NAMES[i + 1]] = None if not ks else float(record.t[ks[0]])
    return {
        "collision": record.collision,
        "crossing_time": record.crossing_time,
        "steps": int(len(record.u)),
        "override_steps": int(np.count_nonzero(record.overridden)),
        "mean_abs_correction": float(np.mean(np.abs(record.u - record.u_desired))) if len(record.u) else 0.0,
        "estimate_first_change": switch,
        "model_violation_steps": {NAMES[i + 1]: int(v["steps"][i]) for i in range(n)},
        "model_violation_steps_all_modes": {NAMES[i + 1]: int(v["hull_steps"][i]) for i in range(n)},
        "foes_flagged": {NAMES[i + 1]: bool(v["flagged"][i]) for i in range(n)},
        **overshoot_stats(record, setup),
        "control_seconds_per_step": float(record.control_seconds.mean()) if len(record.u) else None,
        "sumo_seconds_per_step": float(record.step_seconds.mean()) if len(record.u) else None,
        **({"junction_check": record.info["junction_check"]} if "junction_check" in record.info else {}),
    }


def _parse_replay(replay: str | None) -> tuple[int, int, int, int] | None:
    """``SEED:CHUNK_SIZE:CHUNK:EPISODE`` of ``--replay``, checked (None: not given)."""
    if replay is None:
        return None
    try:
        seed, size, chunk, index = (int(p) for p in str(replay).split(":"))
    except ValueError:
        raise field_error(ConfigError, "--replay", "must be SEED:CHUNK_SIZE:CHUNK:EPISODE (integers)",
                          replay) from None
    if seed < 0 or size < 1 or chunk < 0 or not 0 <= index < size:
        raise field_error(ConfigError, "--replay", "needs SEED >= 0, CHUNK_SIZE >= 1, CHUNK >= 0 and "
                          "0 <= EPISODE < CHUNK_SIZE", replay)
    return seed, size, chunk, index


def _replay_episode(replay: tuple[int, int, int, int], duration: float, scenario: Any = None) -> Any:
    """Episode ``EPISODE`` of chunk ``CHUNK`` of a SUMO campaign (the chunk seeds do not depend
    on the number of episodes)."""
    from hmhs.integrations.sumo.campaign import SumoCampaignSpec, chunk_episodes

    seed, size, chunk, index = replay
    spec = SumoCampaignSpec(episodes=(chunk + 1) * size, seed=seed, chunk_size=size, duration=duration,
                            scenario=scenario)
    return chunk_episodes(spec, chunk)[index]


#: The SUMO route file written into the output folder for a user's network (vehicle types only).
VTYPE_FILE = "vtypes.rou.xml"


def _scenario(net: str | None, routes: str | None, ego_route: str | None, out: str) -> Any:
    """The scenario of ``--net/--routes/--ego-route`` (None: the shipped junction), checked and
    its scene built before anything is written; SUMO's route file will be ``OUT/vtypes.rou.xml``."""
    from pathlib import Path

    if net is None:
        for flag, v in (("--routes", routes), ("--ego-route", ego_route)):
            if v is not None:
                raise field_error(ConfigError, flag,
                                  "needs --net (the shipped junction has its own routes)", v)
        return None
    from hmhs.integrations.sumo.scenario import scenario_from_network
    from hmhs.integrations.sumo.supervision import scenario_setup

    edges = None if ego_route is None else tuple(str(ego_route).split(","))
    sc = scenario_from_network(net, routes, edges)
    sc = sc.with_sumo_routes(str((Path(out) / VTYPE_FILE).absolute()))
    scenario_setup(sc, SUMO_DT)  # zones and calibration: every error before any work
    return sc


def _write_vtypes(folder: Any, scenario: Any) -> None:
    from hmhs.integrations.sumo.scenario import vtype_document

    if scenario is not None:
        write_file(folder / VTYPE_FILE, vtype_document(scenario.vtype_file))


def _kinds(measurement: Any) -> tuple[str, ...]:
    """The supervisors a run compares: with a measurement setting also the negative control."""
    from hmhs.integrations.sumo.campaign import DEFAULT_SUPERVISORS
    from hmhs.integrations.sumo.measured import MEASURED_SUPERVISORS

    return DEFAULT_SUPERVISORS if measurement is None else MEASURED_SUPERVISORS


@recorded("sumo run")
def run(out: str = "runs/sumo", duration: float = 30.0, figures: bool = True,
        replay: str | None = None, measurement: Any = None, net: str | None = None,
        routes: str | None = None, ego_route: str | None = None) -> str:
    """Body of ``hmhs sumo run``: the default episode with hmhs, mode-unaware and no supervisor.

    Writes ``summary.json`` (the three runs, the scene's zones and calibrated modes, the episode)
    and, with ``figures``, ``snapshots_<run>.png`` (top-down, SUMO's coordinates) and
    ``timeline_<run>.png`` for each run; ``provenance.json`` records what ran. ``replay``
    (``SEED:CHUNK_SIZE:CHUNK:EPISODE``) runs that episode of a campaign (``evaluate`` with that seed
    and chunk size; the chunk seeds do not depend on the number of episodes) instead of the
    shipped one. ``measurement`` (``hmhs.measurement.ErrorSetting``, the ``--position-error``
    ... options): the supervisors read SUMO's state with errors (``measured.sensor``; the same
    errors for every run, seed in the summary) and decide for every consistent state
    (``measured.MeasuredFallbackController``), plus the negative control ``hmhs-ignore-errors``.
    ``net`` / ``routes`` / ``ego_route`` (``--net``, ``--routes``, ``--ego-route``): a user's
    network (``scenario.scenario_from_network``); the episode is then ``--replay 0:1:0:0`` unless
    another is given. Returns the printed report.
    """
    from hmhs.app.campaign_report import write_json
    from hmhs.integrations.sumo import campaign as sumo_campaign
    from hmhs.integrations.sumo import figures as fig
    from hmhs.integrations.sumo import measured
    from hmhs.integrations.sumo.episode import EpisodeSpec, SumoSession
    from hmhs.integrations.sumo.network import NET_FILE
    from hmhs.integrations.sumo.supervision import fourway_setup, scenario_setup, violations

    duration = _check_duration(duration)
    check_delays(measurement, SUMO_DT)  # the junction's step, 0.1 s
    which = _parse_replay(replay)
    if net is not None:
        _require_libsumo()
    scenario = _scenario(net, routes, ego_route, out)
    if scenario is not None and measurement is not None:
        raise field_error(ConfigError, "--net", "runs with exact readings (reading errors: the shipped "
                          "junction only)", net)
    folder = output_folder(out)
    _require_libsumo()
    _write_vtypes(folder, scenario)
    if scenario is not None and which is None:
        which = (0, 1, 0, 0)
    spec = (EpisodeSpec(duration=duration, **DEFAULT_EPISODE) if which is None
            else _replay_episode(which, duration, scenario))
    error_seed = None if measurement is None else measured.episode_error_seed(measurement, spec.seed)
    seeds = {"sumo": spec.seed} if measurement is None else {"sumo": spec.seed, "errors": error_seed}
    record = record_run(folder, {"episode": spec, "dt": 0.1, "figures": bool(figures), "replay": replay,
                                 "measurement": measurement,
                                 **({} if scenario is None else {"scenario": scenario})},
                        seeds=seeds, sumo=_sumo_version())
    setup = fourway_setup(0.1) if scenario is None else scenario_setup(scenario, 0.1)
    session = (SumoSession(dt=setup.dt, zones_end=setup.zones_end) if scenario is None else
               SumoSession(dt=setup.dt, zones_end=setup.zones_end, setup=setup, junction_check=True))
    names_all = _names(setup)
    runs: dict[str, Any] = {}
    records = {}
    for kind in _kinds(measurement):
        ctl = sumo_campaign.controller(setup, kind, measurement)
        measure = setup.measure if measurement is None else measured.sensor(measurement, setup, error_seed)
        rec = session.run(spec, ctl, setup.driver, measure=measure, record_xy=True)
        records[kind] = rec
        runs[kind] = _summary(rec, setup)
    summary = {
        "episode": {**dataclasses.asdict(spec), "replay": replay},
        "scene": setup.describe(),
        "measurement": None if measurement is None else {**measurement.to_dict(), "error_seed": error_seed},
        "runs": runs,
    }
    write_json(folder / "summary.json", summary)
    written = ["summary.json"]
    if figures:
        paths = [setup.paths["ego"], *(setup.paths[r] for r in setup.foe_routes)]
        titles = {"hmhs": "hmhs supervisor (estimates of the foes' modes)",
                  "hmhs-ignore-errors": "hmhs ignoring the reading errors (negative control)",
                  "unaware": "mode-unaware supervisor (estimates frozen at {go, yield})",
                  "none": "no supervisor (the nominal driver alone)"}
        for kind, rec in records.items():
            names = (f"ego ({kind})", *names_all[1:])
            est = None
            if kind != "none":
                est = [", ".join(f"{i + 1}:{'/'.join(sorted(e[i]))}" for i in range(len(setup.foe_routes)))
                       if e is not None else "" for e in rec.estimate]
                est = [f"estimates {s}" for s in est]
            where = "SUMO four-way junction" if scenario is None else f"SUMO network {scenario.name}"
            f = fig.snapshots(rec, str(NET_FILE) if scenario is None else scenario.net_file,
                              _snapshot_times(rec, setup.zones), names, setup.zones,
                              paths, estimate_text=est, title=f"{where}: {titles[kind]}")
            save_figure(f, folder / f"snapshots_{kind}.png")
            mask = violations(rec, setup)["mask"]
            f = fig.timelines(rec, names, setup.zones,
                              estimate_codes=None if kind == "none" else _estimate_codes(rec, mask),
                              estimate_labels=ESTIMATE_LABELS, violations=mask,
                              title=f"SUMO episode: {titles[kind]}")
            save_figure(f, folder / f"timeline_{kind}.png")
            written += [f"snapshots_{kind}.png", f"timeline_{kind}.png"]
    record["outputs"] = written + ([] if scenario is None else [VTYPE_FILE])
    where = "four-way" if scenario is None else f"{scenario.name} ({len(setup.zones)} foes)"
    lines = [f"SUMO {where} episode ({duration:g} s simulated), results in {folder}:"]
    for kind, r in runs.items():
        col = r["collision"]
        hit = "none" if col is None else f"with {col['with']} ({col['foe_type']}) at {col['time']:.1f} s"
        crossed = "-" if r["crossing_time"] is None else f"{r['crossing_time']:.1f} s"
        lines.append(
            f"  {kind:18s} collision: {hit}; crossed: {crossed}"
            f"; overridden steps: {r['override_steps']}/{r['steps']}"
        )
    lines += _flag_lines(runs)
    lines.append("  wrote " + ", ".join(written) + ", provenance.json")
    return "\n".join(lines)


def _flag_lines(runs: dict[str, Any]) -> list[str]:
    """Plain words for the monitor's flags of a run (a flag is the monitor working, not a fault)."""
    lines = []
    for kind, r in runs.items():
        flagged = [f for f, v in r.get("foes_flagged", {}).items() if v]
        if not flagged:
            continue
        parts = []
        for f in flagged:
            n, n_all = r["model_violation_steps"][f], r["model_violation_steps_all_modes"][f]
            why = ("outside every mode's band" if n_all else
                   "inside another mode's band: e.g. a yielder setting off again")
            parts.append(f"{f} ({n} step{'s' if n != 1 else ''} outside its estimated mode, {why})")
        lines.append(f"{kind}: flagged {'; '.join(parts)}.")
    if lines:
        lines.append("A flagged foe drove outside the acceleration band of its estimated mode; from "
                     "then on the supervisor assumes its whole acceleration envelope (decisions stay "
                     "sound from states outside the envelope's capture set; docs/sumo.md, 'The "
                     "monitor'). A flag is the monitor working, not a fault.")
    return [textwrap.fill(line, width=100, initial_indent="  ", subsequent_indent="    ")
            for line in lines]


@recorded("sumo evaluate")
def evaluate(
    episodes: int = 2000,
    workers: int = 0,
    out: str = "runs/sumo/evaluate",
    seed: int = 0,
    chunk_size: int = 50,
    duration: float = 30.0,
    progress: bool = True,
    scheduler: str | None = None,
    resume: bool = False,
    measurement: Any = None,
    supervisors: str | None = None,
    net: str | None = None,
    routes: str | None = None,
    ego_route: str | None = None,
) -> str:
    """Body of ``hmhs sumo evaluate``: a campaign on Dask chunks; ``metrics.json``, a figure, a table.

    Every chunk is persisted as it finishes in ``<out>/chunks`` (``hmhs.campaign.store``);
    ``resume=True`` reopens that store and runs only the missing chunks (same specification
    required), so an interrupted campaign ends with the same metrics; ``provenance.json`` records
    what ran (``hmhs.app.runs``: a resumed run keeps the earlier attempts). ``measurement``
    (``hmhs.measurement.ErrorSetting``): readings with errors and delays, the measured
    controllers and the negative control ``hmhs-ignore-errors`` (``SumoCampaignSpec``).
    ``supervisors``: comma-separated names to run instead of the default set (e.g. the ablation
    ``hmhs-no-monitor``), checked by ``SumoCampaignSpec``. ``net`` / ``routes`` / ``ego_route``:
    a user's network (``scenario.scenario_from_network``; exact readings; ``metrics.json`` then
    has the scene, and per supervisor SUMO's junction foes against the zones).
    """
    from hmhs.app.campaign_report import write_json
    from hmhs.campaign.runner import chunk_seed, execute
    from hmhs.integrations.sumo.campaign import SumoCampaignSpec, campaign_metrics, run_chunk, type_names

    episodes = _check_int("--episodes", episodes, 1)
    workers = _check_int("--workers", workers, 0)
    seed = _check_int("--seed", seed, 0)
    chunk_size = _check_int("--chunk-size", chunk_size, 1)
    duration = _check_duration(duration)
    check_delays(measurement, SUMO_DT)  # the junction's step, 0.1 s
    kinds = _kinds(measurement) if supervisors is None else tuple(
        dict.fromkeys(k.strip() for k in str(supervisors).split(",") if k.strip()))
    if net is not None:
        _require_libsumo()
    scenario = _scenario(net, routes, ego_route, out)
    spec = SumoCampaignSpec(episodes=episodes, seed=seed, chunk_size=chunk_size, duration=duration,
                            supervisors=kinds, measurement=measurement, scenario=scenario)
    folder = output_folder(out)
    _require_libsumo()
    _write_vtypes(folder, scenario)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    store = open_chunks(folder, spec, kind="sumo-evaluate", chunks=spec.chunks, resume=resume)
    record = record_run(
        folder, spec, resume=resume,
        seeds={"campaign": spec.seed, "chunks": [chunk_seed(spec.seed, i) for i in range(spec.chunks)]},
        execution={"workers": workers, "scheduler": scheduler, "resume": resume}, sumo=_sumo_version(),
    )
    with store as st:
        chunks = execute(run_chunk, spec, spec.chunks, workers=workers, scheduler=scheduler,
                         progress=progress, label="SUMO chunks", store=st)
        st.mark_complete()
    wall = time.perf_counter() - t0
    metrics = campaign_metrics(spec, chunks)
    if scenario is not None:
        from hmhs.integrations.sumo.campaign import setup_of

        metrics["scene"] = setup_of(spec).describe()
    metrics["wall_seconds"] = wall
    metrics["workers"] = workers
    metrics["episodes_per_second"] = episodes / wall
    metrics["load_average_before"] = list(load0)
    metrics["load_average_after"] = list(os.getloadavg())
    write_json(folder / "metrics.json", metrics)
    arrays = {"foe_types": np.concatenate([c["episode"]["foe_types"] for c in chunks]),
              "sumo_seed": np.concatenate([c["episode"]["sumo_seed"] for c in chunks]),
              "error_seed": np.concatenate([c["episode"]["error_seed"] for c in chunks])}
    for name in spec.supervisors:  # per-episode results, to re-analyse without re-running SUMO
        for key in chunks[0]["results"][name]:
            arrays[f"{name}.{key}"] = np.concatenate([c["results"][name][key] for c in chunks])
    buf = io.BytesIO()  # then one atomic write (write_file), never through a link
    np.savez_compressed(buf, type_names=np.array(type_names(spec)), **arrays)
    write_file(folder / "episodes.npz", buf.getvalue())
    save_figure(_campaign_figure(metrics), folder / "campaign.png")
    record["outputs"] = ["metrics.json", "episodes.npz", "campaign.png", "chunks/"]
    if scenario is not None:
        record["outputs"].append(VTYPE_FILE)
    lines = [] if scenario is None else [
        f"SUMO network {scenario.name}: ego route {','.join(scenario.ego.edges)}, junctions "
        f"{','.join(scenario.junctions)}, {len(metrics['scene']['foes'])} foe routes"]
    lines += [f"SUMO campaign: {episodes} episodes, seed {seed}, {workers} workers, {wall:.0f} s "
             f"({episodes / wall:.1f} episodes/s; load {load0[0]:.1f}); results in {folder}"]
    if measurement is not None:
        lines.append("  readings: " + ", ".join(f"{k} {v}" for k, v in measurement.to_dict().items()))
    lines.append(f"  {'supervisor':18s} {'collisions':>10s} {'95% upper':>9s} {'crossed':>8s} "
                 f"{'cross t med':>11s} {'overr. %':>8s} {'outside model':>13s} {'Δ > gap':>8s}")
    for name, m in metrics["supervisors"].items():
        ct = m["crossing_time"]["median"]
        lines.append(f"  {name:18s} {m['collisions']:10d} {m['collision_rate_upper95']:9.4f} "
                     f"{m['crossed']:8d} {'-' if ct is None else format(ct, '.2f'):>11s} "
                     f"{100 * m['override_share']:8.2f} "
                     f"{m['model_violations']['steps_outside_estimate']:13d} {m['gap_exceeded_steps']:8d}")
    for name, m in metrics["supervisors"].items():
        if "junction_check" in m:
            j = m["junction_check"]
            lines.append(f"  {name}: SUMO junction foes reported {j['conflicts_reported']} times, "
                         f"{j['uncovered']} not covered by a zone")
    if "intent_saves" in metrics:
        s = metrics["intent_saves"]
        saved = s["crossing_time_saved"]
        lines.append(f"  knowing the intent (hmhs vs unaware, {s['paired_episodes']} paired episodes): "
                     f"crossing time saved mean {_fmt_s(saved['mean'])}, median {_fmt_s(saved['median'])}, "
                     f"override steps {s['override_steps']['unaware']} -> {s['override_steps']['hmhs']}")
    if "rss_comparison" in metrics:
        c = metrics["rss_comparison"]
        lines.append(f"  claim '{c['claim']}': {c['status']}")
        for name, chk in c["checks"].items():
            lo, hi = chk["ci"]
            lines.append(f"    {name}: {chk['status']} (Δ = {chk['mean_difference']:.3g}, 95 % CI "
                         f"[{lo:.3g}, {hi:.3g}], {chk['episodes']} paired episodes)")
    return "\n".join(lines)


def _sumo_version() -> str | None:
    """libsumo's version string (provenance)."""
    try:
        import libsumo

        return str(libsumo.getVersion()[1])
    except Exception:  # noqa: BLE001 - provenance must not fail a run
        return None


def _fmt_s(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} s"


#: Supervisor names in plain words, for figure axes.
_SUPERVISOR_LABELS = {"hmhs": "hmhs", "unaware": "mode-unaware", "none": "no supervisor",
                      "hmhs-no-monitor": "hmhs\nwithout monitor",
                      "hmhs-ignore-errors": "hmhs ignoring\nreading errors",
                      "rss": "RSS"}


def _campaign_figure(metrics: dict[str, Any]) -> Any:
    import matplotlib.pyplot as plt

    sups = list(metrics["supervisors"])
    labels = [_SUPERVISOR_LABELS.get(s, s) for s in sups]
    xs_sup = np.arange(len(sups))
    types = list(metrics["foe_type_counts"])
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    ax = axes[0]
    bottom = np.zeros(len(sups))
    for t in types:
        vals = np.array([metrics["supervisors"][s]["collisions_by_foe_type"][t] for s in sups])
        ax.bar(xs_sup, vals, bottom=bottom, label=t)
        bottom += vals
    for i, s in enumerate(sups):
        ax.annotate(str(metrics["supervisors"][s]["collisions"]), (i, bottom[i]), ha="center", va="bottom")
    ax.set_ylim(0, 1.5 * max(float(bottom.max()), 1.0))  # room for the counts and the legend
    ax.set_ylabel(f"collisions detected by SUMO (of {metrics['episodes']} episodes)")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title("collisions, by type of the foe hit", fontsize=9)
    ax.legend(fontsize=7, title="foe type", title_fontsize=7, loc="upper right")
    ax = axes[1]
    shares = [100 * metrics["supervisors"][s]["override_share"] for s in sups]
    ax.bar(xs_sup, shares, color="tab:gray")
    for i, share in enumerate(shares):
        ax.annotate(f"{share:.1f} %", (i, share), ha="center", va="bottom")
    ax.set_ylim(0, 1.15 * max(max(shares), 1.0))
    ax.set_ylabel("overridden steps (% of ego steps)")
    ax.set_title("how often the supervisor changed the driver's input", fontsize=9)
    for a in axes[:2]:
        a.set_xticks(xs_sup)
        a.set_xticklabels(labels, fontsize=8)
    ax = axes[2]
    shown = "hmhs" if "hmhs" in metrics["supervisors"] else sups[0]
    m = metrics["supervisors"][shown]
    bt = m["model_violations"]["by_foe_type"]
    share_est = [100 * bt[t]["outside_estimate"] / max(bt[t]["foe_steps"], 1) for t in types]
    share_all = [100 * bt[t]["outside_all_modes"] / max(bt[t]["foe_steps"], 1) for t in types]
    xs = np.arange(len(types))
    ax.bar(xs - 0.2, share_est, 0.4,
           label="outside the bounds the supervisor used\n(its estimate; the envelope once flagged)")
    ax.bar(xs + 0.2, share_all, 0.4, label="outside every mode (go or yield)")
    ax.set_xticks(xs)
    ax.set_xticklabels(types, fontsize=8)
    ax.set_ylabel("steps outside the calibrated model (%)")
    who = _SUPERVISOR_LABELS.get(shown, shown).replace("\n", " ")
    ax.set_title(f"SUMO drivers outside the calibrated model\n(runs of {who})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
