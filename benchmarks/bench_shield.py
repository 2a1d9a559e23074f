"""Benchmark: the Gymnasium shield's time per step against highway-env's own step time.

Run: ``python benchmarks/bench_shield.py [--episodes 5] [--seed 0] [--env ID] [--intent estimated] [--rss]``

Runs shielded episodes (aggressive policy; ``--intent``: the shield's route source, see
``ShieldSettings.intent``) and measures, per policy step,
the time of ``env.step`` (highway-env: 15 substeps of all vehicles) and the shield's own time
(observation of the road, conflict zones of new vehicles, windows, plan feasibility, monitor).
The first episode also pays for the conflict-zone geometry of each new pair of paths (cached per
process afterwards), so both the first-episode and the later-episode figures are printed. The
machine's load average (``os.getloadavg``) is printed with the numbers: on a shared machine the
wall times scale with it; CPU time of this process is printed as well.

``--rss`` (needs ``hmhs[rss]``) runs RSS's shield (:class:`hmhs.integrations.rss.highway.RssShield`,
same observation) on the same episodes right after, in the same process, and prints both
shields' cost per decision: the whole shield step (observation, decision, monitor) and the
decision alone (``decide``: hmhs's plans against the windows; RSS's world model,
``calculateProperResponse`` and the action choice).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env", default="intersection-v0")
    parser.add_argument("--intent", default="estimated", choices=("estimated", "worst-case", "oracle"))
    parser.add_argument("--rss", action="store_true", help="also RSS's shield on the same episodes")
    args = parser.parse_args()
    if args.rss:
        compare_rss(args)
        return

    import gymnasium as gym
    import highway_env  # noqa: F401
    import numpy as np

    from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = SafetyShield(gym.make(args.env), ShieldSettings(intent=args.intent))
    load0 = os.getloadavg()
    cpu0 = time.process_time()
    per_episode = []
    for ep in range(args.episodes):
        env.reset(seed=args.seed + ep)
        shield, sim = [], []
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(2)
            shield.append((env.decision_seconds, env.decision_cpu))
            sim.append((env.env_seconds, env.env_cpu))
            done = term or trunc
        per_episode.append((np.array(shield), np.array(sim)))
    cpu = time.process_time() - cpu0
    load1 = os.getloadavg()
    first_s, first_e = per_episode[0]
    later = per_episode[1:] or per_episode
    ls = np.concatenate([s for s, _ in later])
    le = np.concatenate([e for _, e in later])
    print(f"{args.env}, intent {args.intent}, seed {args.seed}, {args.episodes} episodes")
    print(f"load average at start {load0[0]:.2f} / end {load1[0]:.2f} (1 min); CPU time {cpu:.1f} s")
    for col, what in ((1, "CPU time (load-independent)"), (0, "wall time")):
        print(
            f"{what}: first episode ({first_s.shape[0]} steps, pays the zone geometry of new path pairs): "
            f"shield {1e3 * first_s[:, col].mean():.1f} ms/step, "
            f"env {1e3 * first_e[:, col].mean():.1f} ms/step"
        )
        print(
            f"{what}: later episodes ({ls.shape[0]} steps): shield mean {1e3 * ls[:, col].mean():.1f} ms, "
            f"p50 {1e3 * np.median(ls[:, col]):.1f}, p95 {1e3 * np.quantile(ls[:, col], 0.95):.1f} ms/step; "
            f"env mean {1e3 * le[:, col].mean():.1f} ms, p50 {1e3 * np.median(le[:, col]):.1f} ms/step; "
            f"shield / env = {ls[:, col].mean() / le[:, col].mean():.3f}"
        )


def compare_rss(args) -> None:
    """hmhs's shield and RSS's shield on the same episodes (aggressive policy), one after the other."""
    import gymnasium as gym
    import highway_env  # noqa: F401
    import numpy as np

    from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings
    from hmhs.integrations.rss.highway import RssShield

    load0 = os.getloadavg()
    rows = []
    for name, cls in (("hmhs", SafetyShield), ("rss", RssShield)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            env = cls(gym.make(args.env), ShieldSettings(intent=args.intent))
        decide = env.decide
        cost = []

        def timed(action, decide=decide, cost=cost):
            c = time.process_time()
            out = decide(action)
            cost.append(time.process_time() - c)
            return out

        env.decide = timed
        step, sim = [], []
        for ep in range(args.episodes):
            env.reset(seed=args.seed + ep)
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(2)
                step.append(env.decision_cpu)
                sim.append(env.env_cpu)
                done = term or trunc
        env.close()
        skip = len(cost) // max(args.episodes, 1)  # the first episode pays the zone geometry
        d, st, e = (np.array(x[skip:] or x) for x in (cost, step, sim))
        rows.append((name, d.size, 1e3 * d.mean(), 1e3 * np.median(d), 1e3 * st.mean(), 1e3 * e.mean()))
    load1 = os.getloadavg()
    print(f"{args.env}, intent {args.intent}, seed {args.seed}, {args.episodes} episodes, aggressive policy; "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f}; CPU ms per policy step, later episodes")
    print("| shield | decisions | decide mean | decide p50 | shield step (all) | env step |")
    print("|---|---|---|---|---|---|")
    for name, n, dm, dp, sm, em in rows:
        print(f"| {name} | {n} | {dm:.2f} | {dp:.2f} | {sm:.2f} | {em:.2f} |")


if __name__ == "__main__":
    main()
