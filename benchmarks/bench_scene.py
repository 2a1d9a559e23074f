"""Benchmark of hmhs.scene: N = 1 against the Prop. 15 code it replaces, and N = 4.

Run: ``python benchmarks/bench_scene.py [--states 1000000] [--decisions 20000] [--repeats 5]
[--threads 1]``

Measures, with ``NUMBA_NUM_THREADS`` threads (default 1, as bench_intersection.py):

- N = 1 (the paper's intersection, ``hmhs.examples.paper_scene``): membership
  throughput of the old ``OrderCaptureSet`` and of the scene's ``PlanCaptureSet`` on the same
  random states, ``decide`` latency (p50/p99) of ``OrderSupervisor`` and of ``PlanSupervisor``
  on the same states, and ``decide_batch`` time per state, old and new in the same run;
- N = 4 (``random_scene(4, 4)``, switch-once family): ``decide`` latency, ``decide_batch``
  throughput and membership throughput on states with real conflicts
  (``hmhs.scenes.conflict_states``) and on uniform states, for the reference kernels
  (``PlanSupervisor(kernels="reference")``) and the fast ones (the default) in the same run,
  and the floor every one of them pays: the Lemma 1 windows alone (``windows_batch``).

Prints the load average with the numbers (the machine is shared).

Results (2-core x86-64, no GPU, 2026-12-24, one thread, CPU-time rates; docs/scene.md has the
goals and floors). Before: commit e86a1b5, load 0.2-0.4. After: commit 54bb934, load 5.6-6.0,
reference and fast kernels alternated in one run, three runs:

    path                              before     after: reference -> fast     ratio
    N=4 decide() p99, all             89.9 us    147-160 -> 95-99 us          1.5-1.7
    N=4 decide() p99, override        215 us     347-379 -> 210-230 us        1.6-1.7
    N=4 decide_batch, conflicts       0.21 M/s   0.14 -> 0.22-0.24 M/s        1.53-1.66
    N=4 decide_batch, uniform         0.94 M/s   0.57-0.66 -> 0.64-0.69 M/s   0.97-1.20
    N=4 membership, conflicts         0.65 M/s   0.43-0.45 -> 0.62-0.68 M/s   1.39-1.57
    N=4 windows only (floor)          -          3.1-3.5 M/s
"""

from __future__ import annotations

import argparse
import os
import sys

if __name__ == "__main__":  # threads must be fixed before numba starts
    _t = "1"
    if "--threads" in sys.argv:
        _t = sys.argv[sys.argv.index("--threads") + 1]
    os.environ.setdefault("NUMBA_NUM_THREADS", _t)

import time  # noqa: E402

import numpy as np  # noqa: E402

from hmhs.examples import intersection as ix  # noqa: E402
from hmhs.examples.paper_scene import paper_intersection  # noqa: E402
from hmhs.scenes import conflict_states, random_scene  # noqa: E402
from hmhs.supervisor.plans import PlanSupervisor  # noqa: E402


def best_of(fn, repeats: int) -> tuple[float, float]:
    """(best wall time, best process CPU time) of ``fn()`` over ``repeats`` runs."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def latencies(decide, states: np.ndarray, ud: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    decide(states[0], float(ud[0]))
    lat = np.empty(len(states))
    over = np.empty(len(states), dtype=bool)
    for i in range(len(states)):
        xi, ui = states[i], float(ud[i])
        t0 = time.perf_counter_ns()
        d = decide(xi, ui)
        lat[i] = (time.perf_counter_ns() - t0) / 1e3
        over[i] = d.overridden
    return lat, over


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--decisions", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows: list[tuple[str, str, str]] = []
    load0 = os.getloadavg()[0]

    # --- N = 1: old vs new on the same states --------------------------------------------
    scene = paper_intersection()
    q1 = ix.Q1
    old_sup = ix.supervisor()
    old_cap = ix.capture_sets()[q1]
    new_sup = scene.supervisor()
    new_cap = scene.capture_set((q1,))
    x = np.column_stack([rng.uniform(0, 600, args.states), rng.uniform(2, 30, args.states),
                         rng.uniform(0, 600, args.states), rng.uniform(2, 30, args.states)])
    old_cap.contains(x[:10])
    new_cap.contains(x[:10])
    for name, cap in (("old OrderCaptureSet", old_cap), ("new PlanCaptureSet", new_cap)):
        best, cpu = best_of(lambda cap=cap: cap.contains(x), args.repeats)
        rows.append((f"N=1 membership, {name}", f"{args.states / best / 1e6:.1f} M/s",
                     f"wall, best of {args.repeats}; CPU {args.states / cpu / 1e6:.1f} M/s"))
    n = args.decisions
    xs = np.column_stack([rng.uniform(300, 560, n), rng.uniform(2, 30, n),
                          rng.uniform(300, 560, n), rng.uniform(2, 30, n)])
    ud = rng.uniform(-1, 1, n)
    for name, fn in (("old OrderSupervisor", lambda s, u: old_sup.decide(q1, s, u)),
                     ("new PlanSupervisor", lambda s, u: new_sup.decide((q1,), s, u))):
        lat, over = latencies(fn, xs, ud)
        p50, p99 = np.percentile(lat, [50, 99])
        rows.append((f"N=1 decide(), {name}", f"p50 {p50:.2f} µs",
                     f"p99 {p99:.1f} µs; {100 * over.mean():.0f}% overridden"))
    ib = np.zeros(n, dtype=np.int64)
    old_sup.decide_batch(ib[:10], xs[:10], ud[:10])
    new_sup.decide_batch(ib[:10, None], xs[:10], ud[:10])
    for name, fn in (("old", lambda: old_sup.decide_batch(ib, xs, ud)),
                     ("new", lambda: new_sup.decide_batch(ib[:, None], xs, ud))):
        best, cpu = best_of(fn, args.repeats)
        rows.append((f"N=1 decide_batch({n}), {name}", f"{n / best / 1e6:.2f} M/s",
                     f"CPU {n / cpu / 1e6:.2f} M/s"))

    # --- N = 4: reference and fast kernels on the same states -------------------------------
    s4 = random_scene(4, 4)
    fast4 = s4.supervisor()
    ref4 = PlanSupervisor(fast4.ego, fast4.u_bounds, fast4.agents, fast4.zones, s4.accel_bounds,
                          fast4.dt, family=fast4.family, horizon=fast4.horizon,
                          kernels="reference")
    est4 = s4.initial_estimate
    x4 = conflict_states(s4, rng, max(n, 100_000))
    u4 = rng.uniform(*s4.u_bounds, len(x4))
    i4 = np.zeros((len(x4), 4), dtype=np.int64)
    # uniform random states over the scene's extent (as the N = 1 rows): most are far from a
    # conflict or past it, as on a real road
    xu = np.empty_like(x4)
    xu[:, 0] = rng.uniform(0.0, max(z.ego[1] for _, z in s4.zones) + 20.0, len(xu))
    xu[:, 1] = rng.uniform(s4.ego.vmin, s4.ego.vmax, len(xu))
    for i, a in enumerate(s4.agents):
        xu[:, 2 + 2 * i] = rng.uniform(0.0, max(z.agent[1] for z in a.zones) + 20.0, len(xu))
        xu[:, 3 + 2 * i] = rng.uniform(a.dynamics.vmin, a.dynamics.vmax, len(xu))
    sups = (("reference", ref4), ("fast", fast4))
    # interleaved: each state's decision timed with both kernels in turn, each batch alternated,
    # so a change of the machine's load hits both columns alike
    lat = {k: np.empty(n) for k, _ in sups}
    over = {k: np.empty(n, dtype=bool) for k, _ in sups}
    for _, sup4 in sups:
        sup4.decide(est4, x4[0], float(u4[0]))
    for i in range(n):
        xi, ui = x4[i], float(u4[i])
        for label, sup4 in sups:
            t0 = time.perf_counter_ns()
            d = sup4.decide(est4, xi, ui)
            lat[label][i] = (time.perf_counter_ns() - t0) / 1e3
            over[label][i] = d.overridden
    for label, _ in sups:
        ov = over[label]
        for name, sel in (("all", np.ones(n, bool)), ("pass-through", ~ov), ("override", ov)):
            if sel.any():
                p50, p99 = np.percentile(lat[label][sel], [50, 99])
                rows.append((f"N=4 decide(), {name}, {label}", f"p50 {p50:.1f} µs",
                             f"p99 {p99:.1f} µs; {int(sel.sum())} decisions ({s4.plan_family})"))
    caps = {label: sup4.capture_set(est4) for label, sup4 in sups}
    for label, sup4 in sups:
        sup4.decide_batch(i4[:10], x4[:10], u4[:10])
        sup4.decide_batch(i4[:5000], x4[:5000], u4[:5000])
        caps[label].contains(x4[:10])
        caps[label].contains(x4[:5000])
    jobs = []
    for kind, xs in (("conflicts", x4), ("uniform", xu)):
        fns = {label: (lambda xs=xs, s=sup4: s.decide_batch(i4, xs, u4)) for label, sup4 in sups}
        jobs.append((f"N=4 decide_batch({len(xs)}), {kind}", len(xs), fns,
                     lambda xs=xs: f"{100 * float(fast4.decide_batch(i4, xs, u4)[1].mean()):.0f}%"
                                   " overridden"))
    jobs.append((f"N=4 membership({len(x4)})", len(x4),
                 {label: (lambda c=caps[label]: c.contains(x4)) for label, _ in sups},
                 lambda: f"{100 * float(caps['fast'].contains(x4).mean()):.0f}% captured"))
    for name, count, fns, note in jobs:
        wall = {label: [] for label in fns}
        cpu = {label: [] for label in fns}
        for _ in range(args.repeats):
            for label, fn in fns.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                wall[label].append(time.perf_counter() - t0)
                cpu[label].append(time.process_time() - c0)
        for label in fns:
            rows.append((f"{name}, {label}", f"{count / min(wall[label]) / 1e6:.2f} M/s",
                         f"CPU {count / min(cpu[label]) / 1e6:.2f} M/s; {note()}"))
        rows.append(("  ratio fast / reference (CPU)",
                     f"{min(cpu['reference']) / min(cpu['fast']):.2f}", ""))
    # floor: the Lemma 1 windows of the four zones, which every decision
    # and membership test evaluates before any plan (unvalidated here)
    fast4.windows_batch(i4[:10], x4[:10])
    best, cpu = best_of(lambda: fast4.windows_batch(i4, x4), args.repeats)
    rows.append((f"N=4 windows only({len(x4)}), floor", f"{len(x4) / best / 1e6:.2f} M/s",
                 f"CPU {len(x4) / cpu / 1e6:.2f} M/s"))

    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  {'result':>14}  notes")
    print("-" * (w + 60))
    for name, res, note in rows:
        print(f"{name:<{w}}  {res:>14}  {note}")
    print(f"\nload average: {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end, on "
          f"{os.cpu_count()} CPUs; NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS')}")


if __name__ == "__main__":
    main()
