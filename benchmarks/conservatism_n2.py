"""Conservatism of the N-agent capture set (plan families) for N = 2, by feedback game search.

Run: ``python benchmarks/conservatism_n2.py [--scenes 3] [--states 4000] [--depth 6] [--dt 0.5]``

Method (named in docs/scene.md): *sampled-time feedback game search with extremal agents*. For a
state ``x`` in the computed capture set of the initial joint estimate, the ego plays a feedback
strategy: at every sample it picks ``u ∈ {u_L, u_H}`` (held for ``dt``) after seeing the state;
each agent answers with a constant acceleration ``∈ {a_low, a_high}`` of its estimate's band over
the step (bang-bang, chosen adversarially after the ego's choice). A node is WON for the ego when
the state is outside the computed capture set (sound: from there the supervisor guarantees
safety against every agent behaviour), LOST when a collision happens inside the step (exact
closed-form windows) and UNDECIDED at the depth limit. ``x`` is *escapable* when the ego wins the
depth-limited game tree (AND over the four agent answers, OR over the two ego inputs).

What the numbers mean: escapable states are captured by the plan-family set although a
feedback strategy escapes them against the extremal bang-bang adversary, i.e. an estimate of the
conservatism (against the true adversary, whose accelerations may vary inside a step and take
intermediate values, some of them may be truly captured; with a deeper search more states may
turn out escapable). Reported with the constant family (Prop. 15 plans) and the switch-once
family on the same states.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hmhs.kinematics import advance, occupancy_window
from hmhs.scenes import conflict_states, random_scene
from hmhs.tolerances import guard


def collides(scene, x: np.ndarray, u: float, acc: np.ndarray) -> bool:
    dt = scene.dt
    for i, z in scene.zones:
        a0, b0 = occupancy_window(scene.ego, x[0], x[1], u, *z.ego)
        a1, b1 = occupancy_window(scene.agents[i].dynamics, x[2 + 2 * i], x[3 + 2 * i],
                                  acc[i], *z.agent)
        if max(float(a0), float(a1)) <= min(float(b0), float(b1), dt) + guard(dt):
            return True
    return False


def step(scene, x: np.ndarray, u: float, acc: np.ndarray) -> np.ndarray:
    y = x.copy()
    p, v = advance(scene.ego, x[0], x[1], u, scene.dt)
    y[0], y[1] = float(p), float(v)
    for i, a in enumerate(scene.agents):
        p, v = advance(a.dynamics, x[2 + 2 * i], x[3 + 2 * i], acc[i], scene.dt)
        y[2 + 2 * i], y[3 + 2 * i] = float(p), float(v)
    return y


def escapable(scene, cap, bands, x: np.ndarray, depth: int, stats: dict) -> bool:
    stats["nodes"] += 1
    if not bool(cap.contains(x)):
        return True
    if depth == 0:
        return False
    ul, uh = scene.u_bounds
    combos = [np.array(c) for c in np.array(np.meshgrid(*bands)).T.reshape(-1, len(bands))]
    for u in (ul, uh):
        ok = True
        for acc in combos:
            if collides(scene, x, u, acc) or not escapable(scene, cap, bands,
                                                           step(scene, x, u, acc), depth - 1,
                                                           stats):
                ok = False
                break
        if ok:
            return True
    return False


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--states", type=int, default=4000)
    ap.add_argument("--depth", type=int, default=6)
    ap.add_argument("--dt", type=float, default=0.5)
    ap.add_argument("--max-captured", type=int, default=150)
    args = ap.parse_args()
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    print(f"{'scene':>6} {'family':>12} {'captured':>9} {'searched':>9} {'escapable':>10} "
          f"{'share':>7} {'nodes':>9}")
    for seed in range(args.scenes):
        base = random_scene(1000 + seed, 2, dt=args.dt)
        rng = np.random.default_rng(seed)
        x = conflict_states(base, rng, args.states)
        for family in ("constant", "switch-once"):
            scene = base if family == base.plan_family else __import__("dataclasses").replace(
                base, family=family)
            est = scene.initial_estimate
            cap = scene.capture_set(est)
            bounds = [scene.accel_bounds[i][q] for i, q in enumerate(est)]
            bands = [np.array(b) for b in bounds]
            inside = np.flatnonzero(cap.contains(x))
            pick = inside[: args.max_captured]
            stats = {"nodes": 0}
            esc = sum(escapable(scene, cap, bands, x[k], args.depth, stats) for k in pick)
            share = esc / max(len(pick), 1)
            print(f"{seed:>6} {family:>12} {len(inside):>9} {len(pick):>9} {esc:>10} "
                  f"{100 * share:>6.1f}% {stats['nodes']:>9}")
    print(f"\n{args.states} conflict states per scene (hmhs.scenes.conflict_states), dt = {args.dt}, "
          f"depth {args.depth} steps; {time.perf_counter() - t0:.0f} s; load {load0:.1f} -> "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
