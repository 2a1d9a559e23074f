"""Decision latency with the measurement model vs without, same run.

    python benchmarks/bench_noise.py [--states 200000] [--repeat 5]
    python benchmarks/bench_noise.py --scene four-way      # N = 3 agents, 3 zones

Three numbers per side, measured in one process on the same states (record ``uptime`` with them;
the machine is shared):

1. kernel, per state: the exact batch decision on states vs the robust one on boxes (25 cm /
   0.05 m/s around the same states): ``OrderSupervisor.decide_batch`` vs
   ``RobustOrderSupervisor.decide_box`` (intersection), ``PlanSupervisor.decide_batch`` vs
   ``scene_decide_box_batch`` (four-way);
2. scalar call: ``OrderSupervisor.decide`` vs ``RobustOrderSupervisor.decide`` (intersection),
   ``PlanSupervisor.decide`` vs ``scene_decide_box`` (four-way), one state / one box;
3. closed-loop step (1000 episodes in lockstep): the scene loop with the exact supervisor and
   estimator vs the measured loop (``SceneMeasuredController``: random errors 25 cm / 0.05 m/s,
   measurement and actuation delays 0.3 s: filter, monitors, propagation over the delays,
   robust decision), time per step.

Prints one JSON object (ratios robust / exact; the target is <= 2).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--states", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=20261216)
    ap.add_argument("--scene", default="intersection", choices=("intersection", "four-way"))
    args = ap.parse_args()

    from hmhs.examples import intersection as ix
    from hmhs.measurement import ErrorSetting, MeasurementModel
    from hmhs.supervisor.robust import RobustOrderSupervisor, scene_decide_box, scene_decide_box_batch

    rng = np.random.default_rng(args.seed)
    n = args.states
    if args.scene == "four-way":
        from hmhs.examples import four_way as fw

        p = fw.campaign_model()
        scene = p.scene
        sup = scene.supervisor()
        boxes = p.boxes(None)
        x = boxes[:, 0] + rng.random((n, boxes.shape[0])) * (boxes[:, 1] - boxes[:, 0])
        err = np.tile([0.25, 0.05], scene.n_agents + 1)
        lo, hi = x - err, x + err
        for j, dyn in enumerate([scene.ego, *[a.dynamics for a in scene.agents]]):
            lo[:, 2 * j + 1] = np.clip(lo[:, 2 * j + 1], dyn.vmin, dyn.vmax)
            hi[:, 2 * j + 1] = np.clip(hi[:, 2 * j + 1], dyn.vmin, dyn.vmax)
        idx = np.column_stack([rng.integers(0, len(e.modes), n) for e in scene.estimators])
        ud = rng.uniform(*scene.u_bounds, n)
        bounds = sup.accel_rows(idx)
        sup.decide_batch(idx[:10], x[:10], ud[:10])
        scene_decide_box_batch(sup, bounds[:10], lo[:10], hi[:10], ud[:10])
        t_exact = _best(lambda: sup.decide_batch(idx, x, ud), args.repeat) / n
        t_box = _best(lambda: scene_decide_box_batch(sup, bounds, lo, hi, ud), args.repeat) / n
        m = 2000
        ests = [tuple(scene.estimators[a].modes[idx[i, a]] for a in range(scene.n_agents))
                for i in range(m)]

        def exact_calls():
            for i in range(m):
                sup.decide(ests[i], x[i], ud[i])

        def robust_calls():
            for i in range(m):  # the decision alone, as decide() (no margin search)
                scene_decide_box(sup, ests[i], lo[i], hi[i], ud[i], margin=False)
    else:
        p = ix.IntersectionParams()
        sup = ix.supervisor(p)
        rob = RobustOrderSupervisor(sup)
        x = np.column_stack([rng.uniform(300, 500, n), rng.uniform(3, 28, n), rng.uniform(200, 500, n),
                             rng.uniform(3, 28, n)])
        err = np.array([0.25, 0.05, 0.25, 0.05])
        lo, hi = x - err, x + err
        idx = rng.integers(0, len(sup.estimates), n)
        ud = rng.uniform(-1, 1, n)
        sup.decide_batch(idx[:10], x[:10], ud[:10])
        rob.decide_box(idx[:10], lo[:10], hi[:10], ud[:10])
        t_exact = _best(lambda: sup.decide_batch(idx, x, ud), args.repeat) / n
        t_box = _best(lambda: rob.decide_box(idx, lo, hi, ud), args.repeat) / n

        m = 2000
        ests = [sup.estimates[i] for i in idx[:m]]

        def exact_calls():
            for i in range(m):
                sup.decide(ests[i], x[i], ud[i])

        def robust_calls():
            for i in range(m):
                rob.decide(ests[i], lo[i], hi[i], ud[i])

    exact_calls(), robust_calls()
    s_exact = _best(exact_calls, args.repeat) / m
    s_box = _best(robust_calls, args.repeat) / m

    # closed loop
    from hmhs.campaign.core import model_context, run_variant
    from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes

    ctx = model_context(p)
    batch = sample_episodes(EpisodeDistribution(), p, args.episodes, args.steps, rng, ctx.capture_initial)
    d = batch.w * p.d_bar
    desired = desired_input(batch, p, 0.5, p.dt)
    dt = p.dt
    setting = ErrorSetting(MeasurementModel(0.25, 0.05, 0.3, 0.3), policy="random", seed=args.seed)

    def loop(measurement):
        return lambda: run_variant("estimator", ctx, batch.initial_state, batch.switch_times, d, desired,
                                   args.steps * dt, measurement=measurement)

    loop(None)()
    loop(setting)()
    rep = max(1, args.repeat // 2)
    l_exact = _best(loop(None), rep) / args.steps
    l_box = _best(loop(setting), rep) / args.steps
    out = {
        "scene": args.scene,
        "load_1min": os.getloadavg()[0],
        "kernel_ns_per_state": {"exact": round(t_exact * 1e9, 1), "measured": round(t_box * 1e9, 1),
                                "ratio": round(t_box / t_exact, 2)},
        "scalar_us_per_call": {"exact": round(s_exact * 1e6, 2), "measured": round(s_box * 1e6, 2),
                               "ratio": round(s_box / s_exact, 2)},
        "closed_loop_ms_per_step": {"episodes": args.episodes, "exact": round(l_exact * 1e3, 2),
                                    "measured": round(l_box * 1e3, 2), "ratio": round(l_box / l_exact, 2)},
        "seed": args.seed,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
