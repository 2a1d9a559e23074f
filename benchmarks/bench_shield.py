"""Benchmark: the Gymnasium shield's time per step against highway-env's own step time.

Run: ``python benchmarks/bench_shield.py [--episodes 5] [--seed 0] [--env ID] [--intent estimated]``

Runs shielded episodes (aggressive policy; ``--intent``: the shield's route source, see
``ShieldSettings.intent``) and measures, per policy step,
the time of ``env.step`` (highway-env: 15 substeps of all vehicles) and the shield's own time
(observation of the road, conflict zones of new vehicles, windows, plan feasibility, monitor).
The first episode also pays for the conflict-zone geometry of each new pair of paths (cached per
process afterwards), so both the first-episode and the later-episode figures are printed. The
machine's load average (``os.getloadavg``) is printed with the numbers: on a shared machine the
wall times scale with it; CPU time of this process is printed as well.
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
    args = parser.parse_args()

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


if __name__ == "__main__":
    main()
