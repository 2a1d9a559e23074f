"""How near the N-agent supervisor's override is to the nearest admissible input.

Run: ``python benchmarks/nearest_admissible.py [--states 20000] [--grid 2001] [--seed 20261216]``

For random conflict states (``hmhs.scenes.conflict_states``) of random scenes (N = 2, 3, 4), the
desired input is drawn uniformly in the input bounds. Where the supervisor
overrides and some input is admissible, the admissible set is sampled on a dense grid of inputs
(admissible <=> ``decide`` passes it unchanged) and the nearest admissible grid input is compared
with the returned one. Reported: CPU per override, overrides, how many of those with an admissible
bound returned an input farther than the nearest grid input by more than one grid step (a nearer
admissible input exists) and the excess, and how many had admissible inputs but no admissible
bound (eq. (4) fallback; no in-model run from outside the capture set reaches such a state).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hmhs.scenes import conflict_states, random_scene


def measure(scene, rng: np.random.Generator, n: int, grid: int) -> dict:
    sup = scene.supervisor()
    x = conflict_states(scene, rng, n)
    ul, uh = scene.u_bounds
    ud = rng.uniform(ul, uh, n)
    full = tuple(frozenset(m.name for m in a.modes) for a in scene.agents)
    idx = np.tile(sup.estimate_index(full), (n, 1))
    u, over = sup.decide_batch(idx, x, ud)
    us = np.linspace(ul, uh, grid)
    step = us[1] - us[0]
    rows = np.flatnonzero(over)
    t0 = time.process_time()
    sup.decide_batch(idx[rows], x[rows], ud[rows])
    cpu = (time.process_time() - t0) / max(rows.size, 1)
    worse = []
    inner = []  # admissible inputs exist but neither bound is admissible
    checked = 0
    for r in rows:
        xr = np.repeat(x[r][None, :], grid, axis=0)
        _, o = sup.decide_batch(np.repeat(idx[r][None, :], grid, axis=0), xr, us)
        ok = ~o
        if not ok.any():
            continue  # capture set: eq. (4) fallback, no admissible input
        checked += 1
        best = float(np.min(np.abs(us[ok] - ud[r])))
        got = abs(float(u[r]) - float(ud[r]))
        if not (ok[0] or ok[-1]):
            inner.append(got - best)
        elif got > best + step:
            worse.append(got - best)
    worse = np.asarray(worse)
    return {"override CPU (us)": round(cpu * 1e6, 1), "states": n, "overrides": int(rows.size),
            "with admissible input": checked,
            "nearer input exists": int(worse.size),
            "excess mean (m/s^2)": float(worse.mean()) if worse.size else 0.0,
            "excess max (m/s^2)": float(worse.max()) if worse.size else 0.0,
            "no admissible bound (eq. (4) fallback)": len(inner)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=20000)
    ap.add_argument("--grid", type=int, default=2001)
    ap.add_argument("--seed", type=int, default=20261216)
    a = ap.parse_args()
    print(f"seed {a.seed}, {a.states} states per scene, input grid {a.grid} points")
    rng = np.random.default_rng(a.seed)
    scenes = [(f"random N={k} #{s}", random_scene(a.seed + s, k)) for k in (2, 3, 4)
              for s in range(2)]
    for name, sc in scenes:
        t0 = time.perf_counter()
        res = measure(sc, rng, a.states, a.grid)
        print(f"{name:16s} {res}  ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
