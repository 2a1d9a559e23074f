"""Golden master: hashes of the exact bytes of hmhs's results, for refactors that must not change them.

Every entry is the SHA-256 of a canonical byte encoding of one result: arrays as dtype, shape and
raw bytes (C order), JSON outputs as sorted-key JSON with floats at full precision (``repr``) and
the fields that legitimately differ between runs (wall and CPU times, the output folder, the
absolute path of a shipped file) removed. Equality is exact: a single flipped bit in a decision,
a membership, a trajectory, a stored campaign chunk or a metric changes the hash.

What is recorded (groups; ``--only`` picks some):

- ``decisions``: ``decide_batch`` inputs and override flags, and capture-set memberships, on
  seeded states for every supervisor family: the paper's Prop. 15 supervisor (N = 1), the plan
  supervisor (``constant`` and ``switch-once``) on random scenes with N = 1, 2, 3 (states with
  conflicts and uniform states, every joint estimate), the robust box decisions (N = 1 corner
  argument and the N-agent box kernel), and the grid supervisor of Example 3;
- ``run``: every result array of ``hmhs run intersection``'s three runs, and of a noisy run
  (bias errors, delays), through the library;
- ``scenes``: the shipped scene files and the four-way junction, result arrays through the
  library and ``summary.json`` through the CLI;
- ``campaign``: a 400-episode ``hmhs evaluate intersection`` with and without measurement
  errors: every array of every chunk read back from its store, ``metrics.json`` and ``table.md``;
- ``falsify``: a small ``hmhs falsify intersection`` (``falsification.json``);
- ``sumo`` and ``gym`` (skipped without the engine): one ``hmhs sumo run`` and a small
  ``hmhs shield evaluate``.

Run ``python -m tests.golden_master --write`` to record ``tests/golden_master.json`` (only when a
change of results is intended and explained in its commit), ``python -m tests.golden_master``
to compare. The environment (Python, NumPy, numba, SciPy, platform) is stored beside the
hashes: float results are bit-exact only for the same library builds on the same kind of CPU,
so ``tests/test_golden_master.py`` compares only in the recorded environment.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import importlib.util
import json
import math
import platform
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden_master.json"

#: JSON keys whose values differ between identical runs (times, machine, where it was written).
VOLATILE_KEYS = frozenset({
    "seconds", "chunk_seconds", "cpu_seconds", "wall_seconds", "elapsed", "elapsed_s",
    "started", "finished", "timestamp", "host", "hostname", "pid", "folder", "config",
    "steps_per_second", "episodes_per_second", "per_step_us", "timing", "timings",
    "step_seconds", "wall", "cpu", "machine", "python", "packages", "load", "loadavg",
})


# --------------------------------------------------------------------------- canonical bytes
def _canon(obj: Any) -> Any:
    """A JSON-ready structure whose ``json.dumps`` is a canonical byte encoding of ``obj``."""
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype == object:
            return {"__object_array__": [_canon(v) for v in a.ravel().tolist()], "shape": list(a.shape)}
        return {"__array__": a.dtype.str, "shape": list(a.shape),
                "sha256": hashlib.sha256(a.tobytes()).hexdigest()}
    if isinstance(obj, np.generic):
        return _canon(obj.item())
    if isinstance(obj, float):
        if math.isnan(obj):
            return "NaN"
        if math.isinf(obj):
            return "Infinity" if obj > 0 else "-Infinity"
        return {"__float__": repr(obj)}
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, Mapping):
        return {str(k): _canon(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, list | tuple):
        return [_canon(v) for v in obj]
    if isinstance(obj, frozenset | set):
        return sorted(str(v) for v in obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {"__type__": type(obj).__name__,
                **{f.name: _canon(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    return {"__type__": type(obj).__name__}


def digest(obj: Any) -> str:
    """SHA-256 of the canonical encoding of ``obj``."""
    text = json.dumps(_canon(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def volatile(key: str) -> bool:
    """A JSON key of a time measurement or a location (not a result)."""
    return (key in VOLATILE_KEYS or key.endswith("seconds") or key.endswith("seconds_per_step")
            or "per_second" in key or key.endswith(("_us", "_ms", "ms_per_step", "us_per_step"))
            or key.startswith("load_average"))


def scrub(obj: Any) -> Any:
    """``obj`` (parsed JSON) without the :func:`volatile` keys."""
    if isinstance(obj, dict):
        return {k: scrub(v) for k, v in obj.items() if not volatile(k)}
    if isinstance(obj, list):
        return [scrub(v) for v in obj]
    return obj


def json_digest(path: Path) -> str:
    return digest(scrub(json.loads(path.read_text(encoding="utf-8"))))


def result_digest(result: Any) -> str:
    """Digest of a simulation result: every public attribute (arrays exactly)."""
    fields = dataclasses.fields(result) if dataclasses.is_dataclass(result) else ()
    data = {f.name: getattr(result, f.name) for f in fields} if fields else dict(vars(result))
    # a facade's ``scene`` is the result it views: its arrays are hashed as the facade's own
    data.pop("scene", None)
    return digest({k: v for k, v in data.items() if not k.startswith("_")})


@contextmanager
def cli_folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="hmhs-golden-") as tmp:
        yield Path(tmp)


def cli(*args: str) -> None:
    """Run ``hmhs ARGS`` in process; raise with its output on a non-zero exit."""
    from typer.testing import CliRunner

    from hmhs.cli import app

    res = CliRunner().invoke(app, list(args), catch_exceptions=False)
    if res.exit_code != 0:
        raise RuntimeError(f"hmhs {' '.join(args)} exited {res.exit_code}: {res.output[-2000:]}")


# --------------------------------------------------------------------------- groups
def record_decisions() -> dict[str, str]:
    from hmhs.examples import intersection as ix
    from hmhs.scenes import conflict_states, random_scene
    from hmhs.supervisor.plans import FAMILIES
    from hmhs.supervisor.robust import RobustOrderSupervisor, scene_decide_box_batch

    out: dict[str, str] = {}
    rng = np.random.default_rng(20261224)
    # the paper's supervisor (Prop. 15), N = 1
    p = ix.IntersectionParams()
    sup = ix.supervisor(p)
    n = 4000
    x = np.column_stack([rng.uniform(300, 560, n), rng.uniform(p.vmin, p.vmax, n),
                         rng.uniform(300, 560, n), rng.uniform(p.vmin, p.vmax, n)])
    ud = rng.uniform(p.u_low, p.u_high, n)
    sets = ix.capture_sets(p)
    for q in sorted(sets, key=lambda s: "".join(sorted(s))):
        name = "".join(sorted(q))
        out[f"order.contains.{name}"] = digest(np.asarray(sets[q].contains(x)))
        dec = [sup.decide(q, x[i], float(ud[i])) for i in range(0, n, 8)]
        out[f"order.decide.{name}"] = digest([(float(d.u), bool(d.overridden)) for d in dec])
    # robust N = 1: boxes around the states
    rob = RobustOrderSupervisor(sup)
    half = np.array([0.5, 0.1, 0.5, 0.1])
    lo, hi = x - half, x + half
    lo[:, 1] = np.clip(lo[:, 1], p.vmin, p.vmax)
    lo[:, 3] = np.clip(lo[:, 3], p.vmin, p.vmax)
    hi[:, 1] = np.clip(hi[:, 1], p.vmin, p.vmax)
    hi[:, 3] = np.clip(hi[:, 3], p.vmin, p.vmax)
    for j, q in enumerate(rob.estimates):
        idx = np.full(n, j, dtype=np.int64)
        out[f"robust1.decide_box.{''.join(sorted(q))}"] = digest(rob.decide_box(idx, lo, hi, ud))
        out[f"robust1.admissible_box.{''.join(sorted(q))}"] = digest(rob.admissible_box(idx, lo, hi))
    # plan supervisors on random scenes, N = 1..3, both families
    for family in FAMILIES:
        for n_agents in (1, 2, 3):
            scene = random_scene(7 + n_agents, n_agents, family=family)
            ps = scene.supervisor()
            m = 3000 if n_agents < 3 else 1500
            r = np.random.default_rng(1000 * n_agents + len(family))
            states = conflict_states(scene, r, m)
            uniform = conflict_states(scene, r, m)
            uniform[:, 0] = r.uniform(0.0, 400.0, m)
            for i, a in enumerate(scene.agents):
                uniform[:, 2 + 2 * i] = r.uniform(0.0, 300.0, m)
                uniform[:, 3 + 2 * i] = r.uniform(a.dynamics.vmin, a.dynamics.vmax, m)
            ul, uh = ps.u_bounds
            udm = r.uniform(ul, uh, m)
            sizes = [len(e) for e in ps.estimates]
            combos = np.array(np.meshgrid(*[np.arange(s) for s in sizes], indexing="ij")
                              ).reshape(n_agents, -1).T
            key = f"plans.{family}.N{n_agents}"
            for c in combos:
                idx = np.tile(c, (m, 1)).astype(np.int64)
                cname = "-".join(str(int(v)) for v in c)
                for label, st in (("conflict", states), ("uniform", uniform)):
                    out[f"{key}.decide_batch.{label}.{cname}"] = digest(ps.decide_batch(idx, st, udm))
                    est = [ps.estimates[i][int(c[i])] for i in range(n_agents)]
                    out[f"{key}.contains.{label}.{cname}"] = digest(
                        np.asarray(ps.capture_set(est).contains(st)))
            one = [ps.decide_full([e[0] for e in ps.estimates], states[i], float(udm[i]))
                   for i in range(0, m, 25)]
            out[f"{key}.decide_full"] = digest([(float(d.u), bool(d.overridden), float(d.margin))
                                                for d in one])
            if n_agents >= 2:  # the N-agent box kernel
                bounds = np.array([[scene.agents[i].accel_bounds(ps.estimates[i][0])
                                    for i in range(n_agents)]] * m)
                boxlo = states.copy()
                boxhi = states.copy()
                boxlo[:, 0::2] -= 0.3
                boxhi[:, 0::2] += 0.3
                out[f"{key}.box_decide_batch"] = digest(
                    scene_decide_box_batch(ps, bounds, boxlo, boxhi, udm))
    # the grid supervisor (the braking model of the grid tests)
    from hmhs.pre.grid import GridPre
    from hmhs.supervisor.grid import GridSupervisor
    from tests.test_pre_grid import BAD, braking_settings, braking_system

    op = GridPre(braking_system(), braking_settings((41, 15)))
    key = frozenset({"m"})
    gs = GridSupervisor(op, {key: op(key, BAD)}, dt=0.2)
    g = np.random.default_rng(3)
    lo, hi = np.asarray(op.settings.grid.lower), np.asarray(op.settings.grid.upper)
    pts = g.uniform(lo, hi, (300, len(lo)))
    dec = []
    for pt in pts:
        gs.reset()
        dec.append(gs.decide(key, pt, [float(g.uniform(-1.0, 1.0))]))
    out["grid.braking.decide"] = digest([(np.asarray(d.u), bool(d.overridden), bool(d.certified))
                                         for d in dec])
    return out


def record_run() -> dict[str, str]:
    from hmhs.examples import intersection as ix
    from hmhs.measurement import setting_from_options
    from hmhs.simulate import simulate

    p = ix.IntersectionParams()
    sc = ix.default_scenario(ix.DEFAULT_DURATION, 0)
    out = {
        "intersection.main": result_digest(simulate(ix.closed_loop(p), sc)),
        "intersection.no_supervisor": result_digest(simulate(ix.closed_loop(p, supervised=False), sc)),
        "intersection.frozen": result_digest(simulate(ix.closed_loop(p, estimation=False), sc)),
    }
    for policy in ("random", "bias"):
        m = setting_from_options(position_error=0.25, speed_error=0.05, measurement_delay=0.1,
                                 actuation_delay=0.1, error_policy=policy, seed=3, dt=p.dt)
        out[f"intersection.measured.{policy}"] = result_digest(
            simulate(ix.closed_loop(p, measurement=m), sc))
    return out


def record_scenes() -> dict[str, str]:
    from importlib import resources

    from hmhs import config
    from hmhs.simulate import simulate, simulate_scene

    out: dict[str, str] = {}
    shipped = sorted(r.name for r in resources.files("hmhs.examples").iterdir()
                     if r.name.endswith(".toml"))
    with cli_folder() as tmp:
        for name in shipped:
            path = Path(str(resources.files("hmhs.examples") / name))
            model = config.load(path)
            sc = model.scenario()
            if not isinstance(model, config.ScenarioModel):  # a scene file of N agents
                for label, kw in (("main", {}), ("no_supervisor", {"supervised": False}),
                                  ("frozen", {"estimation": False})):
                    out[f"{name}.{label}"] = result_digest(
                        simulate_scene(model.scene.closed_loop(**kw), sc))
            else:
                for label, kw in (("main", {}), ("no_supervisor", {"supervised": False})):
                    out[f"{name}.{label}"] = result_digest(simulate(model.closed_loop(**kw), sc))
            cli("run", "--config", str(path), "--out", str(tmp / name), "--no-figures")
            out[f"{name}.summary.json"] = json_digest(tmp / name / "summary.json")
        cli("run", "four-way", "--out", str(tmp / "four-way"), "--no-figures")
        out["four-way.summary.json"] = json_digest(tmp / "four-way" / "summary.json")
        cli("run", "intersection", "--out", str(tmp / "ix"), "--no-figures")
        out["intersection.summary.json"] = json_digest(tmp / "ix" / "summary.json")
    return out


def _store_digest(folder: Path) -> str:
    import pyarrow.parquet as pq

    chunks = sorted(folder.glob("chunk-*.parquet"))
    if not chunks:
        raise RuntimeError(f"no chunks in {folder}")
    parts = []
    for c in chunks:
        t = pq.read_table(c)
        parts.append({col: t.column(col).to_numpy(zero_copy_only=False) for col in t.column_names})
    return digest(parts)


def record_campaign() -> dict[str, str]:
    out: dict[str, str] = {}
    with cli_folder() as tmp:
        for label, extra in (("exact", ()),
                             ("errors", ("--position-error", "0.25", "--speed-error", "0.05",
                                         "--measurement-delay", "0.1", "--error-policy", "bias"))):
            d = tmp / label
            cli("evaluate", "intersection", "--episodes", "400", "--chunk-size", "100",
                "--seed", "5", "--out", str(d), "--no-progress", *extra)
            out[f"evaluate.{label}.chunks"] = _store_digest(d / "chunks")
            out[f"evaluate.{label}.metrics.json"] = json_digest(d / "metrics.json")
            out[f"evaluate.{label}.table.md"] = digest((d / "table.md").read_text(encoding="utf-8"))
        d = tmp / "four-way"
        cli("evaluate", "--config", _shipped("four-way.toml"), "--episodes", "100",
            "--chunk-size", "50", "--duration", "20", "--out", str(d), "--no-progress")
        out["evaluate.four-way.chunks"] = _store_digest(d / "chunks")
        out["evaluate.four-way.metrics.json"] = json_digest(d / "metrics.json")
    return out


def _shipped(name: str) -> str:
    from importlib import resources

    return str(resources.files("hmhs.examples") / name)


def record_falsify() -> dict[str, str]:
    with cli_folder() as tmp:
        cli("falsify", "intersection", "--out", str(tmp / "f"), "--corners", "64", "--sobol", "64",
            "--de-popsize", "4", "--de-maxiter", "2", "--horizon", "30")
        files = sorted(p for p in (tmp / "f").glob("*.json") if p.name != "provenance.json")
        return {f"falsify.{p.name}": json_digest(p) for p in files}


def record_sumo() -> dict[str, str]:
    if importlib.util.find_spec("libsumo") is None:
        return {}
    with cli_folder() as tmp:
        cli("sumo", "run", "--out", str(tmp / "s"), "--duration", "20", "--no-figures")
        return {"sumo.run.summary.json": json_digest(tmp / "s" / "summary.json")}


def record_gym() -> dict[str, str]:
    if importlib.util.find_spec("highway_env") is None:
        return {}
    with cli_folder() as tmp:
        cli("shield", "evaluate", "--episodes", "2", "--chunk-size", "2", "--out", str(tmp / "g"),
            "--no-render", "--no-progress")
        out = {"shield.evaluate.metrics.json": json_digest(tmp / "g" / "metrics.json")}
        for c in sorted((tmp / "g" / "chunks").glob("*.json")):
            out[f"shield.evaluate.chunks.{c.name}"] = json_digest(c)
        return out


GROUPS: dict[str, Callable[[], dict[str, str]]] = {
    "decisions": record_decisions, "run": record_run, "scenes": record_scenes,
    "campaign": record_campaign, "falsify": record_falsify, "sumo": record_sumo, "gym": record_gym,
}


def environment() -> dict[str, str]:
    """Library builds and platform whose float results the hashes are exact for."""
    import numba
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "scipy": scipy.__version__,
            "machine": platform.machine(), "system": platform.system()}


def record(groups: list[str] | None = None) -> dict[str, dict[str, str]]:
    return {g: GROUPS[g]() for g in (groups or list(GROUPS))}


def compare(stored: Mapping[str, Mapping[str, str]], now: Mapping[str, Mapping[str, str]]
            ) -> list[str]:
    """Lines naming every entry that differs, is missing or is new."""
    diffs = []
    for g, entries in now.items():
        old = stored.get(g, {})
        for k in sorted(set(old) | set(entries)):
            if old.get(k) != entries.get(k):
                what = ("new" if k not in old else "missing" if k not in entries else "changed")
                diffs.append(f"{g}/{k}: {what}")
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="record tests/golden_master.json")
    ap.add_argument("--only", default="", help="comma-separated groups")
    args = ap.parse_args(argv)
    groups = [g for g in args.only.split(",") if g] or None
    now = record(groups)
    if args.write:
        stored = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {"hashes": {}}
        stored["environment"] = environment()
        stored["hashes"].update(now)
        GOLDEN.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN.name}: {sum(len(v) for v in now.values())} entries")
        return 0
    stored = json.loads(GOLDEN.read_text())
    diffs = compare(stored["hashes"], now)
    print("\n".join(diffs) or f"identical: {sum(len(v) for v in now.values())} entries")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
