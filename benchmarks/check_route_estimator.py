"""Check: the route estimator of the Gymnasium shield never excludes a driver's true route (Def. 10).

Run: ``python benchmarks/check_route_estimator.py --env intersection-v2 --episodes 1000 --seed 0``

Runs highway-env episodes without the shield (random actions), updates one route estimator per
driver from its observed position and heading after every policy step, and compares the
estimate with the driver's true exit read from the simulator (ground truth). Also checks every
driver's acceleration per simulation substep against the band of all modes and records the
accelerations of yielding drivers. Prints one JSON object (counts, extremes, CPU seconds, load
average at start and end).
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="intersection-v2")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--margin", type=float, default=1.0)
    args = parser.parse_args()

    import gymnasium as gym
    import highway_env  # noqa: F401

    from hmhs.integrations.gymnasium.calibration import check_route_estimator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(args.env)
    load0 = os.getloadavg()
    cpu0 = time.process_time()
    out = check_route_estimator(env, args.episodes, args.seed, margin=args.margin)
    out.update(env=args.env, episodes=args.episodes, seed=args.seed, margin=args.margin,
               cpu_seconds=time.process_time() - cpu0, load_start_end=[load0[0], os.getloadavg()[0]])
    print(json.dumps(out, default=str))


if __name__ == "__main__":
    main()
