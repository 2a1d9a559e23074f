"""Benchmark of the intersection application: exact Pre (Prop. 15) and the sampled supervisor.

Run: ``python benchmarks/bench_intersection.py [--states 1000000] [--repeats 5]``

Measures, single thread (the kernels are serial numba loops; NUMBA_NUM_THREADS is set to 1):

- membership throughput of ``Ĉ_q̂ = Pre_L ∩ Pre_H`` and of one ``Pre_u`` on random states,
  of the reference Prop. 15 kernel on the same states in the same run, and the floor of that
  path: the four time bounds of each state alone;
- ``advance`` throughput;
- ``OrderSupervisor.decide`` latency (scalar path, p50/p99), split into pass-through and
  override decisions (states sampled near the capture-set boundary so that both occur);
- ``OrderSupervisor.decide_batch`` time per state for batches of 1e4.

Defaults: L = 500, U = 550, u ∈ [-1, 1], d̄ = 0.4, βa = 0.6, βc = 0, βb = -0.6, k1 = 1,
k2 = 1e-4, k3 = 0, vmin = 2, vmax = 30, dt = 0.1.

Results, ``Pre_L ∩ Pre_H`` membership (2-core x86-64, no GPU, 2026-12-24, CPU-time rates):
before (commit e86a1b5, load 0.2) 23.9 M/s; after (commit 54bb934, load 5.6-6.0, three runs)
reference kernel 17.4-18.4 M/s, select-based kernel 20.5-21.5 M/s (ratio 1.17-1.19), floor (the
four time bounds alone) 23.2-23.7 M/s.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from hmhs._jit import njit  # noqa: E402
from hmhs.examples import intersection as ix  # noqa: E402
from hmhs.kinematics import kernel_tolerances, time_bounds_sel  # noqa: E402
from hmhs.pre import OrderPreSet, advance  # noqa: E402
from hmhs.pre.order import _pre_kernel  # noqa: E402  (the reference kernel, for the ratio)
from hmhs.supervisor import OrderSupervisor  # noqa: E402

# The paper's application with the documented defaults (hmhs.examples.intersection).
V1, V2 = ix.agents()
GAME = ix.game()
ESTIMATES = ix.estimator().modes


def accel_of(modes: frozenset[str]) -> tuple[float, float]:
    return ix.accel_bounds(modes)


def random_states(rng: np.random.Generator, n: int, lo: float = 0.0, hi: float = 600.0):
    return np.column_stack([rng.uniform(lo, hi, n), rng.uniform(2, 30, n),
                            rng.uniform(lo, hi, n), rng.uniform(2, 30, n)])


def best_of(fn, repeats: int) -> tuple[float, float]:
    """(best wall time, best CPU time of this process) of ``fn()`` over ``repeats`` runs.

    On a shared machine the CPU time is the better measure of single-core cost.
    """
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


@njit(cache=True)
def _bounds_only(g, u_in, u_out, a_low, a_high, states):
    """The four ``time_bounds_sel`` of each state (entry and exit of both vehicles), summed."""
    k1, k2, k3, vmin, vmax = g[0], g[1], g[2], g[3], g[4]
    q1, q2, q3, vmin2, vmax2 = g[7], g[8], g[9], g[10], g[11]
    acc = 0.0
    for i in range(states.shape[0]):
        p1, v1, p2, v2 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
        a, b = time_bounds_sel(k1 * u_in - k3, k2, v1, vmin, vmax, g[5] - p1)
        c, d = time_bounds_sel(q1 * a_low - q3, q2, v2, vmin2, vmax2, g[13] - p2)
        e, f = time_bounds_sel(q1 * a_high - q3, q2, v2, vmin2, vmax2, g[12] - p2)
        h, j = time_bounds_sel(k1 * u_out - k3, k2, v1, vmin, vmax, g[6] - p1)
        acc += a + b + c + d + e + f + h + j
    return acc


def near_boundary(cap, rng: np.random.Generator, n: int) -> np.ndarray:
    """States within ±1 m (along p2) of the boundary of ``cap``: overrides happen here."""
    x = random_states(rng, 200 * n, 300.0, 560.0)
    base = cap.contains(x)
    shifted = x.copy()
    shifted[:, 2] += rng.uniform(-1.0, 1.0, len(x))
    flip = base != cap.contains(shifted)
    out = x[flip][:n]
    return out if len(out) else x[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--decisions", type=int, default=20_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows: list[tuple[str, str, str]] = []

    sup = OrderSupervisor(GAME, {e: accel_of(e) for e in ESTIMATES}, 0.1)
    cap = sup.capture_set(ESTIMATES[0])
    pre = OrderPreSet(GAME, 0.3, accel_of(ESTIMATES[0]))
    x = random_states(rng, args.states)
    cap.contains(x[:10])
    pre.contains(x[:10])
    frac = float(cap.contains(x).mean())

    # the reference kernel (branches instead of selects, the same comparisons), alternated
    # with the default one on the same states so that a change of load hits both alike
    g, tol = GAME.kernel_params(), kernel_tolerances(GAME.agent1, GAME.agent2)
    acc = accel_of(ESTIMATES[0])
    out = np.empty(len(x), dtype=np.bool_)
    t_new, t_ref = [], []
    for _ in range(args.repeats):
        t_new.append(best_of(lambda: cap.contains(x), 1))
        t_ref.append(best_of(lambda: _pre_kernel(g, tol, GAME.u_low, GAME.u_high, *acc, x, out), 1))
    best, cpu = min(t[0] for t in t_new), min(t[1] for t in t_new)
    rows.append(("capture set Pre_L ∩ Pre_H membership", f"{args.states / best / 1e6:.1f} M/s",
                 f"wall, best of {args.repeats}; CPU time: {args.states / cpu / 1e6:.1f} M/s; "
                 f"{100 * frac:.1f}% captured"))
    best_r, cpu_r = min(t[0] for t in t_ref), min(t[1] for t in t_ref)
    rows.append(("  same, reference kernel", f"{args.states / best_r / 1e6:.1f} M/s",
                 f"CPU time: {args.states / cpu_r / 1e6:.1f} M/s; ratio (CPU) {cpu_r / cpu:.2f}; "
                 f"same result: {bool(np.array_equal(out, cap.contains(x)))}"))
    # floor: the four time bounds every state needs (the arithmetic of the kernel, no decision)
    _bounds_only(g, GAME.u_low, GAME.u_high, *acc, x[:10])
    best, cpu = best_of(lambda: _bounds_only(g, GAME.u_low, GAME.u_high, *acc, x),
                        args.repeats)
    rows.append(("  floor: the four time bounds alone", f"{args.states / best / 1e6:.1f} M/s",
                 f"CPU time: {args.states / cpu / 1e6:.1f} M/s"))
    best, cpu = best_of(lambda: pre.contains(x), args.repeats)
    rows.append(("Pre_u membership (u = 0.3)", f"{args.states / best / 1e6:.1f} M/s",
                 f"CPU time: {args.states / cpu / 1e6:.1f} M/s"))
    u = rng.uniform(-1, 1, args.states)
    advance(V1, x[:10, 0], x[:10, 1], u[:10], 0.1)
    best, cpu = best_of(lambda: advance(V1, x[:, 0], x[:, 1], u, 0.1), args.repeats)
    rows.append(("advance (vehicle 1, dt = 0.1)", f"{args.states / best / 1e6:.1f} M/s",
                 f"CPU time: {args.states / cpu / 1e6:.1f} M/s"))

    # scalar decisions: half random states, half near the boundary (overrides)
    n = args.decisions
    states = np.concatenate([random_states(rng, n // 2, 300.0, 560.0),
                             near_boundary(cap, rng, n - n // 2)])
    ud = rng.uniform(-1, 1, len(states))
    est = ESTIMATES[0]
    sup.decide(est, states[0], ud[0])
    lat = np.empty(len(states))
    over = np.empty(len(states), dtype=bool)
    for i in range(len(states)):
        xi, ui = states[i], float(ud[i])
        t0 = time.perf_counter_ns()
        d = sup.decide(est, xi, ui)
        lat[i] = (time.perf_counter_ns() - t0) / 1e3
        over[i] = d.overridden
    for name, sel in (("all", np.ones(len(lat), bool)), ("pass-through", ~over),
                      ("override", over)):
        if sel.any():
            p50, p99 = np.percentile(lat[sel], [50, 99])
            rows.append((f"decide() latency, {name}", f"p50 {p50:.1f} µs",
                         f"p99 {p99:.1f} µs; {int(sel.sum())} decisions"))

    # batches of 1e4
    xb = states[:10_000]
    ub = ud[:10_000]
    ib = np.zeros(len(xb), dtype=np.int64)
    sup.decide_batch(ib[:10], xb[:10], ub[:10])
    best, cpu = best_of(lambda: sup.decide_batch(ib, xb, ub), args.repeats)
    rows.append(("decide_batch(1e4), per state", f"{best / len(xb) * 1e9:.0f} ns",
                 f"CPU time: {cpu / len(xb) * 1e9:.0f} ns; "
                 f"{100 * float(sup.decide_batch(ib, xb, ub)[1].mean()):.0f}% overridden"))

    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  {'result':>14}  notes")
    print("-" * (w + 60))
    for name, res, note in rows:
        print(f"{name:<{w}}  {res:>14}  {note}")
    print(f"\nload average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
          "(single-threaded kernels)")


if __name__ == "__main__":
    main()
