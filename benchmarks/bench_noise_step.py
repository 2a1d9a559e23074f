"""The noise-aware controller step against the exact one, same run: SUMO and the online loop.

    python benchmarks/bench_noise_step.py [--sumo-episodes 20] [--episodes 300] [--duration 60]

1. SUMO (needs the sumo extra): ``--sumo-episodes`` episodes of the four-way junction (seeded),
   each run with the exact controller (``FourwaySetup.controller("hmhs")``, exact readings) and
   with ``MeasuredFallbackController`` under (a) 25 cm / 0.05 m/s random errors and (b) the same
   bounds as bias with delays 0.2 s + 0.1 s (the columns of docs/sumo.md's table): mean wall
   time of the controller's ``step`` per SUMO step (``EpisodeRecord.control_seconds``, what
   the campaign reports).
2. Online loop, two-vehicle intersection: ``--episodes`` episodes of ``--duration`` s in lockstep
   (``campaign.core.run_variant("estimator", ...)``, what ``hmhs evaluate intersection`` runs per
   chunk) without and with the measurement model (25 cm / 0.05 m/s bias, delay 0.1 s, as the
   golden master's campaign): time per step.
3. Online ``SceneController.step`` (batch 1) on the two-vehicle scene, exact vs measured
   (25 cm / 0.05 m/s random, delays 0.1 s + 0.1 s), mean time per call over one run.

Prints one JSON object with the load average before and after and the same-run ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def sumo_rows(episodes: int, seed: int) -> dict:
    from hmhs.integrations.sumo import measured
    from hmhs.integrations.sumo.episode import SumoSession, sample_episode
    from hmhs.integrations.sumo.supervision import fourway_setup
    from hmhs.measurement import ErrorSetting, MeasurementModel

    setup = fourway_setup(0.1)
    session = SumoSession(dt=setup.dt, zones_end=setup.zones_end)
    settings = {
        "random 25cm/0.05": ErrorSetting(MeasurementModel(0.25, 0.05), policy="random", seed=0),
        "bias 25cm/0.05, 0.2+0.1 s": ErrorSetting(MeasurementModel(0.25, 0.05, 0.2, 0.1),
                                                  policy="bias", seed=0),
    }
    rng = np.random.default_rng(seed)
    eps = [sample_episode(rng, setup.speed_factors) for _ in range(episodes + 1)]

    def run(ep, setting):
        ctl = measured.controller(setup, "hmhs", setting)
        meas = setup.measure if setting is None else measured.sensor(
            setting, setup, measured.episode_error_seed(setting, ep.seed))
        return session.run(ep, ctl, setup.driver, measure=meas)

    run(eps[0], None)  # warm-up: numba, the first SUMO load
    for s in settings.values():
        run(eps[0], s)
    times: dict[str, list[np.ndarray]] = {"exact": [], **{k: [] for k in settings}}
    for ep in eps[1:]:  # interleaved: every configuration sees the same load
        times["exact"].append(run(ep, None).control_seconds)
        for k, s in settings.items():
            times[k].append(run(ep, s).control_seconds)
    out = {}
    for k, v in times.items():
        c = np.concatenate(v)
        out[k] = {"steps": int(c.size), "mean_us": round(1e6 * c.mean(), 2),
                  "p50_us": round(1e6 * float(np.median(c)), 2)}
    ex = out["exact"]["mean_us"]
    for k in settings:
        out[k]["ratio_mean"] = round(out[k]["mean_us"] / ex, 2)
    return out


def online_loop(episodes: int, duration: float, seed: int, repeat: int) -> dict:
    from hmhs.campaign.core import model_context, run_variant
    from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes
    from hmhs.examples import intersection as ix
    from hmhs.measurement import setting_from_options

    p = ix.IntersectionParams()
    ctx = model_context(p)
    rng = np.random.default_rng(seed)
    steps = int(round(duration / p.dt))
    batch = sample_episodes(EpisodeDistribution(), p, episodes, steps, rng, ctx.capture_initial)
    d = batch.w * p.d_bar
    desired = desired_input(batch, p, 0.5, p.dt)
    m = setting_from_options(position_error=0.25, speed_error=0.05, measurement_delay=0.1,
                             error_policy="bias", seed=seed, dt=p.dt)

    def loop(setting):
        return run_variant("estimator", ctx, batch.initial_state, batch.switch_times, d, desired,
                           steps * p.dt, measurement=setting)

    loop(None), loop(m)
    best = {"exact": np.inf, "measured": np.inf}
    for _ in range(repeat):
        for k, s in (("exact", None), ("measured", m)):
            t = time.perf_counter()
            loop(s)
            best[k] = min(best[k], time.perf_counter() - t)
    out = {"episodes": episodes, "steps": steps,
           "exact_s": round(best["exact"], 3), "measured_s": round(best["measured"], 3),
           "exact_ms_per_step": round(1e3 * best["exact"] / steps, 3),
           "measured_ms_per_step": round(1e3 * best["measured"] / steps, 3),
           "ratio": round(best["measured"] / best["exact"], 2)}
    out.update(_kernel_floor(lambda: loop(m), lambda: loop(None), best["exact"]))
    return out


def _kernel_floor(measured, exact, exact_s: float) -> dict:
    """The arithmetic the noise-aware loop adds: the compiled filter step and monitor tests of
    one measured loop, and its decision kernel against the exact loop's (each call timed; the
    kernels are the module globals the loops call). Floor = exact loop + filter + monitor +
    (robust decision - exact decision)."""
    from hmhs import monitor
    from hmhs.supervisor import order, robust

    spent: dict[str, float] = {}

    def timed(mod, name):
        fn = getattr(mod, name)

        def call(*a):
            t = time.perf_counter()
            r = fn(*a)
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
            return r

        setattr(mod, name, call)
        return fn

    saved = [(mod, name, timed(mod, name)) for mod, name in (
        (robust, "consistent_box_kernel"), (monitor, "monitor_tests"), (robust, "_robust_batch"),
        (order, "_decide_batch")) if hasattr(mod, name)]  # (code before the kernels: fewer)
    try:
        measured()
        exact()
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)
    filt = spent.get("consistent_box_kernel", 0.0)
    mon = spent.get("monitor_tests", 0.0)
    extra = spent.get("_robust_batch", 0.0) - spent.get("_decide_batch", 0.0)
    floor = exact_s + filt + mon + max(extra, 0.0)
    return {"filter_kernel_s": round(filt, 4), "monitor_kernel_s": round(mon, 4),
            "robust_minus_exact_decision_s": round(extra, 4),
            "floor_ratio": round(floor / exact_s, 2)}


def online_controller(steps: int, seed: int) -> dict:
    import dataclasses

    from hmhs.examples import intersection as ix
    from hmhs.measurement import MeasurementModel
    from hmhs.simulate import two_vehicle_scene

    scene = two_vehicle_scene(ix.closed_loop(ix.IntersectionParams()))
    noisy = dataclasses.replace(scene, measurement=MeasurementModel(0.25, 0.05, 0.1, 0.1))
    rng = np.random.default_rng(seed)
    x = np.array([250.0, 20.0, 200.0, 15.0])
    xs, uds = [], []
    for _ in range(steps):  # a plausible drive towards the zones, the readings within bounds
        xs.append(x.copy())
        uds.append(float(rng.uniform(-1, 1)))
        x = x + np.array([x[1] * 0.1, uds[-1] * 0.1, x[3] * 0.1, 0.0])
        x[1] = min(max(x[1], 3.0), 28.0)
    err = np.array([0.25, 0.05, 0.25, 0.05])
    ys = [xi + rng.uniform(-1, 1, 4) * err for xi in xs]
    out = {}
    for k, sc, obs in (("exact", scene, xs), ("measured", noisy, ys)):
        ctl = sc.controller()
        for i in range(10):
            ctl.step(obs[i], uds[i])
        ctl.reset()
        t = time.perf_counter()
        for i in range(steps):
            ctl.step(obs[i], uds[i])
        out[k + "_us"] = round(1e6 * (time.perf_counter() - t) / steps, 2)
    out["ratio"] = round(out["measured_us"] / out["exact_us"], 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sumo-episodes", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--controller-steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=20261216)
    ap.add_argument("--skip", default="", help="comma-separated: sumo, loop, controller")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    out: dict = {"load_before": os.getloadavg()}
    if "sumo" not in skip:
        out["sumo_step"] = sumo_rows(args.sumo_episodes, args.seed)
    if "loop" not in skip:
        out["online_loop"] = online_loop(args.episodes, args.duration, args.seed, args.repeat)
    if "controller" not in skip:
        out["online_controller"] = online_controller(args.controller_steps, args.seed)
    out["load_after"] = os.getloadavg()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
