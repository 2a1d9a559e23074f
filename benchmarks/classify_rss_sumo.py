"""Why RSS collides in SUMO: the rss supervisor's collisions of a SUMO campaign, classified by
RSS's state of the foe's constellation at the last decision before the collision.

Usage::

    python benchmarks/classify_rss_sumo.py --from DIR [--episodes 2000] [--chunk-size 25]
                                            [--seed 20261216] [--duration 20]

``DIR`` is the output folder of ``hmhs sumo evaluate ... --supervisors ...,rss`` with the same
settings (its ``episodes.npz`` says which episodes collided). Each of those episodes is run
again (same chunk, same SUMO seed: SUMO replays it) with the rss controller and a trace of RSS's
state per step; the classes are those of ``classify_rss.py`` (judged safe by a rule, ego brakes
as RSS demands, duty on the other, dangerous at the first decision), crossed with the foe's
driver type. Prints a Markdown table; writes nothing.
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="folder", required=True)
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--chunk-size", type=int, default=25)
    ap.add_argument("--seed", type=int, default=20261216)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()

    from hmhs.integrations.rss.sumo import SumoRssController
    from hmhs.integrations.sumo.campaign import SumoCampaignSpec, chunk_episodes
    from hmhs.integrations.sumo.episode import SumoSession
    from hmhs.integrations.sumo.supervision import fourway_setup

    spec = SumoCampaignSpec(episodes=args.episodes, seed=args.seed, chunk_size=args.chunk_size,
                            duration=args.duration, supervisors=("rss",))
    z = np.load(Path(args.folder) / "episodes.npz")
    collided = np.flatnonzero(z["rss.collision"])
    setup = fourway_setup(spec.dt)
    session = SumoSession(dt=spec.dt, zones_end=setup.zones_end)

    class Tracing(SumoRssController):
        """The rss controller, recording RSS's state of every constellation per decision."""

        def reset(self) -> None:
            super().reset()
            self.trace = []
            self.first = {}

        def step(self, x, u_desired):
            from hmhs.integrations.sumo.supervision import SumoStep

            x = np.asarray(x, dtype=float)
            ud = float(u_desired)
            r = self.sup.restriction(x, 0)
            u = min(max(ud, r.u_low), r.u_high)
            u = min(u, (self.ego_vmax - float(x[1])) / self.dt)
            states = {}
            for st in r.states:
                self.first.setdefault(st.zone, st.is_safe)
                states[st.zone] = (st.is_safe, st.response, st.evaluator)
            self.trace.append(states)
            return SumoStep(u, u != ud, self._estimate, False, float("nan"), self._flags.copy(), 0.0, 0.0)

    counts: collections.Counter[tuple[str, str]] = collections.Counter()
    replayed = 0
    cache: dict[int, list] = {}
    for g in collided:
        chunk, pos = divmod(int(g), args.chunk_size)
        if chunk not in cache:
            cache = {chunk: chunk_episodes(spec, chunk)}
        ep = cache[chunk][pos]
        ctl = Tracing(setup)
        rec = session.run(ep, ctl, setup.driver, measure=setup.measure)
        if rec.collision is None or not str(rec.collision["with"]).startswith("foe"):
            counts[("not replayed as a foe collision", "-")] += 1
            continue
        replayed += 1
        foe = int(rec.collision["with"][3:]) - 1
        kind = str(rec.collision["foe_type"])
        k = len(ctl.trace) - 1  # the decision of the step that ended in the collision
        entry = ctl.trace[k].get(foe) if k >= 0 else None
        if not ctl.first.get(foe, True):
            cls = "dangerous at the first decision"
        elif entry is None:
            cls = "zone not handed to RSS at the collision step"
        elif entry[0]:
            cls = f"judged safe: {entry[2]}"
        elif entry[1] == "BrakeMin":
            cls = "ego brakes as RSS demands; the foe does not give way"
        else:
            cls = "duty on the other"
        counts[(cls, kind)] += 1
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"SUMO, {args.episodes} episodes, seed {args.seed}, chunk {args.chunk_size}, duration "
          f"{args.duration} s: {collided.size} rss collisions in {args.folder}, {replayed} replayed; "
          f"commit {commit}; load {os.getloadavg()[0]:.2f}")
    print("| RSS's state of the foe's constellation at the collision step | foe type | episodes |")
    print("|---|---|---|")
    for (cls, kind), c in sorted(counts.items(), key=lambda kv: -kv[1]):
        print(f"| {cls} | {kind} | {c} |")
    print(f"| total | | {sum(counts.values())} |")


if __name__ == "__main__":
    main()
