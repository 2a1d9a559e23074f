"""Sweeps: a closed loop under measurement errors and delays.

    python benchmarks/sweep_noise.py --episodes 400 --out runs/noise-sweep
    python benchmarks/sweep_noise.py --scene four-way --episodes 400 --out runs/noise-sweep-4way

``--scene intersection`` (default) is the paper's two-vehicle intersection, ``--scene four-way``
the shipped four-way scene (3 human drivers, 3 conflict zones); every vehicle's readings carry
errors within the bounds, and both delays apply.

Three parts, all on the same episodes (``hmhs.campaign`` distribution, fixed seed):

0. (``--parts falsify``) falsification with errors inside the bounds, robust and ignoring them;
1. safety: error levels 5 cm / 0.01 m/s, 25 cm / 0.05 m/s, 1 m / 0.1 m/s x delays 0 and 0.3 s
   (measurement and actuation) x error policies (random, bias, adversarial) x estimators
   (moving average, set membership): collisions of the robust supervisor + robust estimator
   (from initially feasible boxes), true-mode exclusions, and the negative control (exact
   supervisor and estimator fed the readings as if they were the state);
2. cost against the error bound (no delay) and 3. against the delay (fixed bound): override
   rate, crossing time of vehicle 1, and the estimate-shrink delay (time from the switch into b
   to the estimate {b}), with the exact case as the reference.

Writes ``sweep.json`` and ``cost_vs_error.png``, ``cost_vs_delay.png``; prints a table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

LEVELS = [(0.0, 0.0), (0.05, 0.01), (0.1, 0.02), (0.25, 0.05), (0.5, 0.05), (1.0, 0.1)]
SAFETY_LEVELS = [(0.05, 0.01), (0.25, 0.05), (1.0, 0.1)]
DELAYS = [0.0, 0.1, 0.2, 0.3]
POLICIES = ("random", "bias", "adversarial")
RULES = ("estimator", "set-membership")


def _episodes(n: int, steps: int, seed: int, scene: str = "intersection"):
    from hmhs.campaign.core import model_context
    from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes
    from hmhs.examples.intersection import IntersectionParams

    if scene == "four-way":
        from hmhs.examples import four_way

        p = four_way.campaign_model()
    else:
        p = IntersectionParams()
    ctx = model_context(p)
    batch = sample_episodes(EpisodeDistribution(), p, n, steps, np.random.default_rng(seed),
                            ctx.capture_initial)
    return p, ctx, batch, desired_input(batch, p, 0.5, p.dt)


def _metrics(out: dict, steps: int, dt: float, ok: np.ndarray | None = None) -> dict:
    """Per-configuration numbers; collisions and rates over the episodes ``ok`` (default: those
    whose first consistent box admits an input)."""
    ok = ~out["initial_infeasible"] if ok is None else ok
    shrink = out["singleton_time"] - out["b_time"]
    reached_b = np.isfinite(out["b_time"])
    isolated = reached_b & np.isfinite(shrink)
    clear = out["clear_time"]
    return {
        "episodes": int(ok.size),
        "initially_infeasible": int((~ok).sum()),
        "collisions": int(out["collision"][ok].sum()),
        "collisions_all": int(out["collision"].sum()),
        "true_mode_excluded_steps": int(out["violations"].sum()),
        "override_rate": float(out["overrides"][ok].sum() / (ok.sum() * steps)),
        "crossing_time": float(np.nanmean(clear[ok])) if np.any(np.isfinite(clear[ok])) else None,
        "shrink_delay_median": float(np.median(shrink[isolated])) if isolated.any() else None,
        "never_isolated": float(1 - isolated.sum() / max(reached_b.sum(), 1)),
    }


def _run(rule, ctx, batch, desired, steps, model, policy, robust, seed):
    from hmhs.campaign.core import run_variant
    from hmhs.measurement import ErrorSetting

    setting = ErrorSetting(model, policy=policy, robust=robust, seed=seed)
    d = batch.w * ctx.params.d_bar
    return run_variant(rule, ctx, batch.initial_state, batch.switch_times, d, desired,
                       steps * ctx.params.dt, measurement=setting, seed=seed)


def _cost(ctx, batch, desired, steps, configs, seed, label) -> list[dict]:
    """Cost rows on one common set of episodes: those whose first box admits an input in every
    configuration of the part (so that no configuration loses its hardest episodes)."""
    from hmhs.measurement import MeasurementModel

    outs = {}
    for rule in RULES:
        for (ep, ev, delay, policy) in configs:
            m = MeasurementModel(ep, ev, delay, delay)
            key = (rule, ep, ev, delay, policy)
            outs[key] = _run(rule, ctx, batch, desired, steps, m, policy, True, seed)
        print(f"{label}: {rule} done", flush=True)
    ok = np.logical_and.reduce([~o["initial_infeasible"] for o in outs.values()])
    rows = []
    for (rule, ep, ev, delay, policy), out in outs.items():
        ref = outs.get((rule, 0.0, 0.0, 0.0, configs[0][3]))
        row = {"rule": rule, "position_error": ep, "speed_error": ev, "delay": delay, "policy": policy,
               "common_episodes": int(ok.sum()), **_metrics(out, steps, ctx.params.dt, ok)}
        if ref is not None:
            both = ok & np.isfinite(out["clear_time"]) & np.isfinite(ref["clear_time"])
            row["crossing_delay_vs_exact"] = float(np.mean(out["clear_time"][both] - ref["clear_time"][both]))
            row["collisions_all"] = int(out["collision"].sum())
        rows.append(row)
        print(label, {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=20261216)
    ap.add_argument("--out", default="runs/noise-sweep")
    ap.add_argument("--parts", default="safety,error,delay")
    ap.add_argument("--scene", default="intersection", choices=("intersection", "four-way"))
    args = ap.parse_args()
    from hmhs.measurement import MeasurementModel

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    p, ctx, batch, desired = _episodes(args.episodes, round(args.duration / 0.1), args.seed, args.scene)
    steps = round(args.duration / p.dt)
    print(f"{args.scene}: seed {args.seed}, {args.episodes} episodes x {steps} steps", flush=True)
    result: dict = {"scene": args.scene, "seed": args.seed, "episodes": args.episodes, "steps": steps,
                    "load_start": _load()}
    t0 = time.time()
    parts = args.parts.split(",")
    if "safety" in parts:
        rows = []
        for (ep, ev) in SAFETY_LEVELS:
            for delay in (0.0, 0.3):
                m = MeasurementModel(ep, ev, delay, delay)
                for policy in POLICIES:
                    for rule in RULES:
                        row = {"position_error": ep, "speed_error": ev, "delay": delay,
                               "policy": policy, "rule": rule}
                        out = _run(rule, ctx, batch, desired, steps, m, policy, True, args.seed)
                        row["robust"] = _metrics(out, steps, p.dt)
                        ok = ~out["initial_infeasible"]
                        out = _run(rule, ctx, batch, desired, steps, m, policy, False, args.seed)
                        row["naive"] = _metrics(out, steps, p.dt, ok)
                        rows.append(row)
                        r, n = row["robust"], row["naive"]
                        print(f"{ep:5.2f} m {ev:5.2f} m/s {delay:.1f} s {policy:11s} {rule:14s} "
                              f"robust: {r['collisions']} coll ({r['initially_infeasible']} infeasible "
                              f"starts), {r['true_mode_excluded_steps']} excl. | ignoring errors: "
                              f"{n['collisions']} coll, {n['true_mode_excluded_steps']} excl.",
                              flush=True)
        result["safety"] = rows
    if "error" in parts:
        configs = [(ep, ev, 0.0, policy) for (ep, ev) in LEVELS for policy in POLICIES]
        result["cost_vs_error"] = _cost(ctx, batch, desired, steps, configs, args.seed, "error")
    if "delay" in parts:
        configs = [(ep, ev, delay, "random") for delay in DELAYS for (ep, ev) in ((0.0, 0.0), (0.25, 0.05))]
        result["cost_vs_delay"] = _cost(ctx, batch, desired, steps, configs, args.seed, "delay")
    if "falsify" in parts:
        result["falsify"] = _falsify(args)
    if "monitor" in parts:
        result["monitor"] = _monitor(args)
    result["seconds"] = round(time.time() - t0, 1)
    result["load_end"] = _load()
    (out_dir / "sweep.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    _figures(result, out_dir)
    print(f"wrote {out_dir} in {result['seconds']} s")


def _monitor(args: argparse.Namespace, n: int = 200, steps: int = 300) -> list[dict]:
    """Drivers who leave the model (four-way scene): every agent, at a random step in [1, 15) s,
    brakes at its envelope's low end or accelerates at its high end (2.5 resp. 2 m/s² beyond
    every mode band), errors 25 cm / 0.05 m/s; with and without the envelope configured."""
    import dataclasses

    from hmhs.campaign.core import model_context
    from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes
    from hmhs.examples import four_way
    from hmhs.measurement import ErrorSetting, MeasurementModel
    from hmhs.simulate import SceneScenario, simulate_scene

    p = four_way.campaign_model()
    scene = p.scene
    ctx = model_context(p)
    rng = np.random.default_rng(args.seed)
    b = sample_episodes(EpisodeDistribution(), p, n, steps, rng, ctx.capture_initial)
    na = scene.n_agents
    env = [(lo - 2.5, hi + 2.0) for lo, hi in (a.accel_bounds(a.mode_names) for a in scene.agents)]
    start = rng.integers(10, 150, (n, na))
    target = np.where(rng.random((n, na)) < 0.5, [e[0] for e in env], [e[1] for e in env])
    betas = [np.array([m.beta for m in a.modes]) for a in scene.agents]
    dmodel = b.w * p.d_bar
    bound = [max(abs(e[0] - bt.max()), abs(e[1] - bt.min())) + 0.01 for e, bt in zip(env, betas, strict=True)]

    def dist(t, x, mode):
        k = round(t / scene.dt)
        beta = np.stack([betas[i][mode[:, i]] for i in range(na)], axis=1)
        return np.where(k >= start, target - beta, dmodel[:, :, k])

    sc = SceneScenario(initial_state=b.initial_state, switch_times=[b.switch_times[:, i] for i in range(na)],
                       duration=steps * scene.dt, desired_input=desired_input(b, p, 0.5, scene.dt),
                       disturbance=dist, seed=args.seed, disturbance_bound=bound)
    es = ErrorSetting(MeasurementModel(0.25, 0.05), policy="random", seed=args.seed)
    rows, ok = [], None
    for with_env in (True, False):
        agents = tuple(dataclasses.replace(a, envelope=e if with_env else None)
                       for a, e in zip(scene.agents, env, strict=True))
        r = simulate_scene(dataclasses.replace(scene, agents=agents).closed_loop(errors=es), sc)
        s = r.sensing
        first = s["first_violation_time"]
        flagged = np.isfinite(first)
        saturated = 0
        for j, i in zip(*np.nonzero(~flagged), strict=True):
            v = r.states[j, start[j, i] + 1:, 3 + 2 * i]
            dyn = scene.agents[i].dynamics
            saturated += bool(np.all((v <= dyn.vmin + 1e-6) | (v >= dyn.vmax - 1e-6)))
        delay = first[flagged] - start[flagged] * scene.dt
        feasible = ~s["infeasible"] & ~s["initial_infeasible"]
        ok = feasible if ok is None else ok
        rows.append({"envelope": with_env, "agent_episodes": int(n * na), "flagged": int(flagged.sum()),
                     "unflagged_at_a_speed_limit": saturated,
                     "flag_delay_median": float(np.median(delay)), "flag_delay_max": float(delay.max()),
                     "feasible_throughout": int(feasible.sum()),
                     "collisions_feasible": int(r.collision[feasible].sum()),
                     "collisions_in_envelope_feasible": int(r.collision[ok].sum()),
                     "collisions_all": int(r.collision.sum())})
        print("monitor", rows[-1], flush=True)
    return rows


def _load() -> list[float]:
    import os

    return [round(x, 2) for x in os.getloadavg()]


def _falsify(args: argparse.Namespace) -> list[dict]:
    """Falsification (corners, Sobol, differential evolution) with errors inside the bounds."""
    from hmhs.campaign.falsify import FalsificationSpec, falsify
    from hmhs.measurement import ErrorSetting, MeasurementModel

    extra = {}
    if args.scene == "four-way":
        from hmhs.examples import four_way

        extra = {"params": four_way.campaign_model()}
    rows = []
    for (ep, ev), delay in (((0.05, 0.01), 0.0), ((0.25, 0.05), 0.3), ((1.0, 0.1), 0.3)):
        for policy in POLICIES:
            for robust in (True, False):
                setting = ErrorSetting(MeasurementModel(ep, ev, delay, delay), policy=policy,
                                       robust=robust, seed=args.seed)
                spec = FalsificationSpec(supervisor="estimator", corners=256, sobol=256, de_popsize=4,
                                         params=PAPER, de_maxiter=4, seed=args.seed, horizon=30.0,
                                         margin_range=(1e-3, 4.0), measurement=setting,
                                         stop_at_first=not robust, **extra)
                res = falsify(spec)
                row = {"position_error": ep, "speed_error": ev, "delay": delay, "policy": policy,
                       "robust": robust, "evaluations": res.evaluations, "collisions": res.collisions,
                       "first_collision_evaluation": res.first_collision_evaluation,
                       "best_objective": res.best_objective, "seconds": round(res.seconds, 1)}
                rows.append(row)
                print("falsify", row, flush=True)
    return rows


def _figures(result: dict, out_dir: Path) -> None:
    scene = result.get("scene", "intersection")
    names = {"estimator": "moving average", "set-membership": "set membership"}
    colors = {"estimator": "tab:blue", "set-membership": "tab:red"}
    if "cost_vs_error" in result:
        styles = {"random": "-o", "bias": "--s", "adversarial": ":^"}
        series = [(f"{names[rule]}, {policy} errors", colors[rule], styles[policy],
                   lambda r, rule=rule, policy=policy: r["rule"] == rule and r["policy"] == policy)
                  for rule in RULES for policy in POLICIES]
        _panels(result["cost_vs_error"], series, None, [f"{ep:g} m\n{ev:g} m/s" for ep, ev in LEVELS],
                "error bound (position, speed), no delay", f"{scene}: what the measurement errors cost",
                out_dir / "cost_vs_error.png", scene)
    if "cost_vs_delay" in result:
        series = [(f"{names[rule]}, "
                   + ("exact readings" if ep == 0 else f"random errors {ep:g} m / {ev:g} m/s"),
                   colors[rule], "-o" if ep == 0 else "--s",
                   lambda r, rule=rule, ep=ep: r["rule"] == rule and r["position_error"] == ep)
                  for rule in RULES for (ep, ev) in ((0.0, 0.0), (0.25, 0.05))]
        _panels(result["cost_vs_delay"], series, "delay", None,
                "measurement delay = actuation delay (s)", f"{scene}: what the delays cost",
                out_dir / "cost_vs_delay.png", scene)


def _panels(rows, series, xkey, xticks, xlabel, title, path, scene="intersection") -> None:
    """Three panels (override share, crossing delay, estimate-shrink delay), one line per series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("override_rate", "overridden steps (fraction of all steps)"),
              ("crossing_delay_vs_exact", "controlled vehicle clears its zones later by (s, mean)"),
              ("shrink_delay_median", "estimate {b} after the switch to b (s, median)"
               + ("" if scene == "intersection" else ";\nall agents: every estimate {b}"))]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, (key, label) in zip(axes, panels, strict=True):
        for name, color, style, keep in series:
            sel = [r for r in rows if keep(r)]
            x = range(len(sel)) if xkey is None else [r[xkey] for r in sel]
            y = [np.nan if r.get(key) is None else r[key] for r in sel]
            ax.plot(x, y, style, color=color, label=name)
        if xticks is not None:
            ax.set_xticks(range(len(xticks)), xticks, fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].legend(fontsize=8)
    fig.suptitle(f"{title} ({rows[0]['common_episodes']} episodes feasible in every configuration; "
                 "no point: b never isolated)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
