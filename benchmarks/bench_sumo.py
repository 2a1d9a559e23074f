"""SUMO benchmark: the supervisor's time per SUMO step against SUMO's own, and episodes/s on workers.

Usage::

    python benchmarks/bench_sumo.py [--episodes 100] [--campaign 200] [--workers 2] [--seed 0]

1. ``--episodes`` episodes of random traffic in this process with the hmhs supervisor: per step,
   the wall time of ``controller.step`` (estimators + supervisor decision) against the wall time of
   ``libsumo.simulationStep`` (SUMO's own step) and of the state readout through libsumo (getters).
   Target: supervisor <= 20 % of SUMO's step time. Then more episodes with the
   controller's parts timed: its one numba kernel and the Python around it (the timer adds about
   0.1 us).
2. ``--campaign`` episodes x 3 supervisors on a LocalCluster of ``--workers`` process workers
   (the campaign's Dask chunks): wall time and episodes/s (one "episode" = all three supervisors
   on it, plus per supervisor-episode).

The machine is shared: the load average is printed with every number; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np


def _load() -> str:
    a, b, c = os.getloadavg()
    return f"load {a:.2f} {b:.2f} {c:.2f}"


def per_step(episodes: int, seed: int) -> dict[str, float]:
    from hmhs.integrations.sumo.episode import SumoSession, sample_episode
    from hmhs.integrations.sumo.supervision import fourway_setup

    setup = fourway_setup(0.1)
    session = SumoSession(dt=setup.dt, zones_end=setup.zones_end)
    rng = np.random.default_rng(seed)
    # warm-up: numba compilation and the first SUMO load are not part of a step
    session.run(sample_episode(rng, setup.speed_factors), setup.controller("hmhs"), setup.driver)
    ctl, sumo, total, steps = [], [], 0.0, 0
    t0 = time.perf_counter()
    for _ in range(episodes):
        rec = session.run(sample_episode(rng, setup.speed_factors), setup.controller("hmhs"), setup.driver)
        ctl.append(rec.control_seconds)
        sumo.append(rec.step_seconds)
        steps += len(rec.u)
    total = time.perf_counter() - t0
    c, s = np.concatenate(ctl), np.concatenate(sumo)
    return {
        "steps": steps,
        "control_mean_us": 1e6 * c.mean(), "control_p50_us": 1e6 * np.median(c),
        "control_p99_us": 1e6 * np.percentile(c, 99),
        "sumo_mean_us": 1e6 * s.mean(), "sumo_p50_us": 1e6 * np.median(s),
        "overhead_mean": c.mean() / s.mean(), "overhead_p50": np.median(c) / np.median(s),
        "episode_wall_s": total / episodes,
        "other_per_step_us": 1e6 * (total - c.sum() - s.sum()) / steps,
    }


def breakdown(episodes: int, seed: int) -> dict[str, float]:
    """Median wall time (us) per step of the parts of ``FallbackController.step``: the fused numba
    kernel (``supervision._step_kernel``: state check, monitor, detection + estimator, windows,
    decisions), and the Python around it (argument checks, result)."""
    from hmhs.integrations.sumo import supervision
    from hmhs.integrations.sumo.episode import SumoSession, sample_episode
    from hmhs.integrations.sumo.supervision import fourway_setup

    setup = fourway_setup(0.1)
    session = SumoSession(dt=setup.dt, zones_end=setup.zones_end)
    rng = np.random.default_rng(seed)
    kernel = supervision._step_kernel
    times: list[float] = []

    def timed(*a):
        t = time.perf_counter()
        kernel(*a)
        times.append(time.perf_counter() - t)

    supervision._step_kernel = timed  # the module global that step() calls
    try:
        total = []
        for _ in range(episodes + 1):  # the first one warms up
            ep = sample_episode(rng, setup.speed_factors)
            rec = session.run(ep, setup.controller("hmhs"), setup.driver)
            total.append(rec.control_seconds)
    finally:
        supervision._step_kernel = kernel
    k = len(total[0])
    kern = np.array(times[k:])
    c = np.concatenate(total[1:])
    return {"fused kernel (numba call)": 1e6 * float(np.median(kern)),
            "Python (checks, result)": 1e6 * float(np.median(c - kern)),
            "step total": 1e6 * float(np.median(c)), "steps": int(c.size)}


def call_floor(repeats: int = 20000) -> dict[str, float]:
    """What calling any compiled step costs from Python (us): a numba kernel that does nothing,
    called with the controller's argument tuple, and the controller's ``step`` on a fixed state
    (no conflict) for comparison. Measured in a tight loop (warm caches), so below the in-loop
    medians above."""
    from numba import njit

    from hmhs.integrations.sumo.supervision import fourway_setup

    setup = fourway_setup(0.1)
    ctl = setup.controller("hmhs")
    x = np.array([20.0, 10.0, 20.0, 5.0, 20.0, 5.0, 20.0, 5.0])

    @njit
    def noop(x, ud, *args):
        return 0

    args = ctl._args
    noop(x, 1.0, *args)
    ctl.step(x, 1.0)
    out = {}
    for name, f in (("no-op numba call, same arguments", lambda: noop(x, 1.0, *args)),
                    ("controller.step, no conflict", lambda: ctl.step(x, 1.0))):
        t = time.perf_counter()
        for _ in range(repeats):
            f()
        out[name] = 1e6 * (time.perf_counter() - t) / repeats
    return out


def campaign(episodes: int, workers: int, seed: int) -> dict[str, float]:
    from hmhs.campaign.runner import execute
    from hmhs.integrations.sumo.campaign import SumoCampaignSpec, campaign_metrics, run_chunk

    chunk = max(1, episodes // (4 * max(workers, 1)))
    spec = SumoCampaignSpec(episodes=episodes, seed=seed, chunk_size=chunk)
    t0 = time.perf_counter()
    chunks = execute(run_chunk, spec, spec.chunks, workers=workers)
    wall = time.perf_counter() - t0
    m = campaign_metrics(spec, chunks)
    return {"wall_s": wall, "episodes_per_s": episodes / wall,
            "supervisor_episodes_per_s": episodes * len(spec.supervisors) / wall,
            "cpu_s": m["cpu_seconds"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--campaign", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {sys.version.split()[0]}; seed {args.seed}")
    print(f"[{_load()}] per-step timing over {args.episodes} episodes (hmhs supervisor, one process)")
    r = per_step(args.episodes, args.seed)
    print(f"  steps {r['steps']}; controller.step mean {r['control_mean_us']:.1f} us, p50 "
          f"{r['control_p50_us']:.1f} us, p99 {r['control_p99_us']:.1f} us")
    print(f"  SUMO simulationStep mean {r['sumo_mean_us']:.1f} us, p50 {r['sumo_p50_us']:.1f} us")
    print(f"  overhead supervisor / SUMO step: mean {100 * r['overhead_mean']:.1f} %, "
          f"p50 {100 * r['overhead_p50']:.1f} % (goal <= 20 %)")
    print(f"  rest of the loop (libsumo getters, load, bookkeeping): {r['other_per_step_us']:.1f} us/step; "
          f"{r['episode_wall_s'] * 1e3:.1f} ms per episode  [{_load()}]")
    b = breakdown(min(args.episodes, 30), args.seed + 1)
    print(f"[{_load()}] parts of controller.step (median us per step, {b.pop('steps')} steps):")
    for key, val in b.items():
        print(f"  {key:24s} {val:7.1f}")
    print(f"[{_load()}] floor: calling a compiled step from Python (us per call, tight loop)")
    for key, val in call_floor().items():
        print(f"  {key:34s} {val:7.2f}")
    if args.campaign:
        print(f"[{_load()}] campaign {args.campaign} episodes x 3 supervisors, {args.workers} workers")
        c = campaign(args.campaign, args.workers, args.seed)
        print(f"  wall {c['wall_s']:.1f} s: {c['episodes_per_s']:.2f} episodes/s "
              f"({c['supervisor_episodes_per_s']:.2f} supervisor-episodes/s), worker CPU {c['cpu_s']:.1f} s  "
              f"[{_load()}]")


if __name__ == "__main__":
    main()
