"""The grid supervisor's decisions on the wall model, and the hold certificate from one state.

    python benchmarks/bench_grid_supervisor.py [--states 10]

1. Decisions: the flow of ``tests/test_grid_wall.py::test_supervisor_on_hold_sets_passes_the_
   driver_with_margin_and_never_hits`` (the default wall, 41×15 grid, hold horizon
   ``2 vmax / a``, 60 hold substeps, supervisor at ``dt = 0.2``, seed 14): 60 decisions at random
   states, then two reckless drives of 120 decisions. Wall time of Alg. 1 and of the decisions,
   and a digest of every decision (``u``, ``overridden``, ``certified``, ``plan_left``) and of
   the capture masks, to compare two versions of the code (run the script once per checkout,
   ``PYTHONPATH=<checkout>/src``).
2. Same run: ``GridPre.hold_certificate`` from one state (what the supervisor calls for a
   refused input; it stops once every control is certified or its tube met the target) against
   the same state given twice (the grid-node path, which integrates the whole horizon), at
   ``--states`` random states (seed 0), for the driver's input alone and for the driver's input
   with the control samples; the answers must agree.

Prints one JSON object with the load average before and after.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def wall_setup():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for tests
    from tests.test_grid_wall import PARAMS, settings
    from tests.wall_model import wall_estimator, wall_system

    from hmhs.capture import capture_sets
    from hmhs.pre.grid import GridPre

    p = PARAMS[0]
    s = wall_system(p)
    op = GridPre(s, settings(p))
    t0 = time.perf_counter()
    res = capture_sets(wall_estimator(s), s.unsafe, op)
    return p, op, res, time.perf_counter() - t0


def decisions(p, op, res) -> dict:
    """The test's decision flow: wall time and digest."""
    from tests.wall_model import AB, drive

    from hmhs.supervisor.grid import GridSupervisor

    sup = GridSupervisor(op, dict(res), dt=0.2)
    rng = np.random.default_rng(14)
    decs = []
    t0 = time.perf_counter()
    for x in rng.uniform([0.0, 0.0], [p.wall, p.vmax], size=(60, 2)):
        sup.reset()
        decs.append(sup.decide(AB, x, [p.u_high]))
    t1 = time.perf_counter()
    for x0 in ([0.0, 0.0], [10.0, 5.0]):
        sup.reset()
        decs += drive(sup, x0, 120, rng, p)[1]
    t2 = time.perf_counter()
    h = hashlib.sha256()
    for q in sorted(res, key=sorted):
        h.update(np.asarray(res[q].mask, dtype=bool).tobytes())
    for d in decs:
        h.update(repr((np.asarray(d.u).tolist(), d.overridden, d.certified, d.plan_left)).encode())
    return {
        "decisions": len(decs),
        "overridden": sum(d.overridden for d in decs),
        "random_states_s": round(t1 - t0, 2),
        "drives_s": round(t2 - t1, 2),
        "total_s": round(t2 - t0, 2),
        "mean_ms": round(1e3 * (t2 - t0) / len(decs), 1),
        "digest": h.hexdigest()[:16],
    }


def point_certificates(p, op, n_states: int) -> dict:
    """One state against the same state twice (whole horizon), interleaved, same answers."""
    from tests.wall_model import AB

    from hmhs.pre.grid import target_parts

    pre = op.with_step(0.2, 4)  # the supervisor's operator (GridSupervisor(op, ..., dt=0.2))
    boxes, mask = target_parts(op.system.unsafe, pre.settings.grid)
    rng = np.random.default_rng(0)
    xs = rng.uniform([0.0, 0.0], [p.wall, p.vmax], size=(n_states, 2))
    out = {}
    for label, ctl in (("driver input", np.array([[p.u_high]])),
                       ("driver input + samples", np.vstack([[p.u_high], pre.controls]))):
        t_one = t_two = 0.0
        for x in xs:
            t0 = time.perf_counter()
            one = pre.hold_certificate(AB, x[None], np.zeros(2), ctl, boxes, mask)[0]
            t1 = time.perf_counter()
            two = pre.hold_certificate(AB, np.stack([x, x]), np.zeros(2), ctl, boxes, mask)
            t2 = time.perf_counter()
            assert np.array_equal(one, two[0]) and np.array_equal(one, two[1]), x
            t_one, t_two = t_one + t1 - t0, t_two + t2 - t1
        out[label] = {
            "controls": int(ctl.shape[0]),
            "one_state_ms": round(1e3 * t_one / n_states, 1),
            "whole_horizon_ms": round(1e3 * t_two / n_states, 1),
            "ratio": round(t_two / t_one, 2),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=10, help="random states of the certificate timing")
    args = ap.parse_args()
    out: dict = {"load_before": os.getloadavg()}
    p, op, res, t_alg1 = wall_setup()
    out["alg1_s"] = round(t_alg1, 2)
    out["decisions"] = decisions(p, op, res)
    out["hold_certificate"] = point_certificates(p, op, args.states)
    out["load_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
