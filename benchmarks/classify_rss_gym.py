"""The crashes of the ``rss`` variant of ``hmhs shield evaluate``, classified by RSS's own state.

Usage::

    python benchmarks/classify_rss_gym.py --from DIR [--env intersection-v2]

``DIR`` is the output folder of an ``hmhs shield evaluate`` run with the ``rss`` variant. Every
``rss`` episode that crashed there is replayed (same environment seed, same policy and desired
actions: :func:`hmhs.app.shield.run_episode`'s loop), the crash is checked to reproduce, and the
crash is classified by RSS's state at the decision of the crash step for the crash partners
(the crashed vehicles within contact distance, as :meth:`SafetyShield.classify_crash` finds
them):

- ``partner never handed to RSS: <shield class>``: no constellation with it (a vehicle that
  appeared after the decision, a follower, a path that never meets the ego's);
- ``partner judged safe by RSS: <evaluators>``: every constellation with it was safe;
- ``RSS braking since N decisions, commanded``: a constellation with it was dangerous (at this
  and the ``N - 1`` decisions before, ``N`` capped at 3 as ``3+``) and an action in RSS's range
  was applied; ``after <evaluator>`` names the rule that had judged the last safe decision with
  it safe (``first decision`` if none did);
- ``RSS braking ..., no action in range``: dangerous, and no action reaches RSS's range (the
  strongest braking was applied).

Prints one table (counts per class and policy); nothing is asserted.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import warnings
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")


def classify(env, policy: str, seed: int) -> tuple[bool, list[str]]:
    """Replay one episode; whether it crashed, and the class of each crash partner."""
    import numpy as np

    from hmhs.app.shield import _policy_action

    rng = np.random.default_rng(seed)
    env.reset(seed=int(seed))
    u = env.unwrapped
    done = False
    history = []  # RSS's states of every decision
    while not done:
        _, _, term, trunc, info = env.step(_policy_action(policy, env, rng))
        history.append(dict(env.last_states))
        done = term or trunc
        if u.vehicle.crashed:
            break
    if not u.vehicle.crashed:
        return False, []
    ego = u.vehicle
    reach = float(np.hypot(ego.LENGTH, ego.WIDTH)) + 1.0
    partners = [v for v in u.road.vehicles if v is not ego and v.crashed
                and np.linalg.norm(v.position - ego.position) <= 3 * reach]
    shield_classes = [c for c, _ in env.classify_crash()]
    admissible = bool(info["shield"]["admissible"])
    out = []
    for k, v in enumerate(partners or [None]):
        ids = env.object_ids(v) if v is not None else []
        states = [env.last_states[i] for i in ids if i in env.last_states]
        if not states:
            cls = shield_classes[min(k, len(shield_classes) - 1)] if shield_classes else "unexplained"
            out.append(f"partner never handed to RSS: {cls}")
        elif all(s[0] for s in states):
            out.append("partner judged safe by RSS: " + ", ".join(sorted({s[1] for s in states})))
        else:
            n, since = 0, "first decision"
            for past in reversed(history):
                st = [past[i] for i in ids if i in past]
                if st and all(x[0] for x in st):
                    since = ", ".join(sorted({x[1] for x in st}))
                    break
                n += 1
            how = "commanded" if admissible else "no action in range"
            out.append(f"RSS braking since {n if n < 3 else '3+'} decisions, {how}, after {since}")
    return True, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="folder", required=True)
    parser.add_argument("--env", default=None, help="environment id (default: the run's)")
    args = parser.parse_args()
    folder = Path(args.folder)
    spec = json.loads((folder / "chunks" / "spec.json").read_text())
    rows = [json.loads(line) for line in (folder / "episodes.jsonl").read_text().splitlines() if line]
    crashed = [r for r in rows if r["variant"] == "rss" and r["crashed"]]

    import gymnasium as gym
    import highway_env  # noqa: F401

    from hmhs.integrations.rss.highway import RssShield

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = RssShield(gym.make(args.env or spec["env_id"]))
    counts: dict[tuple[str, str], int] = collections.Counter()
    missing = 0
    for r in crashed:
        again, classes = classify(env, r["policy"], int(r["seed"]))
        if not again:
            missing += 1
            continue
        for c in sorted(set(classes)):
            counts[(r["policy"], c)] += 1
    print(f"{len(crashed)} rss crashes in {folder.name}; replayed {len(crashed) - missing}, "
          f"not reproduced {missing}; load average {os.getloadavg()[0]:.2f}")
    print("| class (per episode, a class once) | random | aggressive |")
    print("|---|---|---|")
    for c in sorted({c for _, c in counts}):
        print(f"| {c} | {counts[('random', c)]} | {counts[('aggressive', c)]} |")


if __name__ == "__main__":
    main()
