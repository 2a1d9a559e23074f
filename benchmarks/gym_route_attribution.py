"""Which overrides of the estimator shield come from route hypotheses the driver does not take.

Usage::

    python benchmarks/gym_route_attribution.py --estimator DIR [--oracle DIR2] [--env intersection-v2]

``DIR`` is the output folder of an ``hmhs shield evaluate`` run with the ``estimator`` variant,
``DIR2`` (default ``DIR``) one with the ``oracle`` variant on the same ``--seed``,
``--episodes`` and ``--chunk-size`` (so the same environment seeds; checked episode by
episode). The episodes where the oracle shield arrives without a crash and the estimator shield
does not are replayed with the estimator shield (:func:`hmhs.app.shield.run_episode`'s loop:
same environment seed, same policy and desired actions; each replay's override count is checked
against the run's row). At every step the decision is made twice on the same observation: as
the shield makes it, and with each tracked driver's route hypotheses cut to the route it really
follows (``vehicle.route``, read from the simulator: a diagnosis, never a shield). An override
the second decision does not make is caused by the route ambiguity alone (band, spawn model and
plans are the same in both). For those steps the lane of each driver whose hypotheses were cut
is counted (``o* -> ir*``: its incoming lane, where every exit of its entry is possible).

Prints one table per policy; nothing is asserted.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")


def rows(folder: Path, variant: str) -> dict[tuple[str, int], dict]:
    """The run's rows of ``variant`` by (policy, episode), from ``episodes.jsonl`` or its chunks."""
    f = folder / "episodes.jsonl"
    if f.exists():
        found = [json.loads(line) for line in f.read_text().splitlines()]
    else:
        chunks = sorted((folder / "chunks").glob("chunk-*.json"))
        found = [r for c in chunks for r in json.loads(c.read_text())["rows"]]
    return {(r["policy"], r["episode"]): r for r in found if r["variant"] == variant}


def replay(env, policy: str, seed: int) -> dict:
    """One estimator episode, each step decided also with the true routes."""
    import numpy as np

    from hmhs.app.shield import _policy_action

    rng = np.random.default_rng(seed)
    env.reset(seed=int(seed))
    out = {"steps": 0, "overrides": 0, "route_only": 0, "lanes": collections.Counter()}
    done = False
    while not done:
        desired = _policy_action(policy, env, rng)
        saved, cut = [], []
        for ag in env.tracked_agents():
            route = getattr(ag.vehicle, "route", None)
            if not ag.modelled or ag.estimator is None or not route:
                continue
            keep = tuple(i for i in ag.active if ag.hyps[i].key[1] == route[-1][1])
            if keep and keep != ag.active:
                saved.append((ag, ag.active))
                cut.append("->".join(ag.vehicle.lane_index[:2]))
                ag.active = keep
        _, true_route_over, _, _ = env.decide(desired)
        for ag, active in saved:
            ag.active = active
        _, _, term, trunc, info = env.step(desired)  # decides again, as the shield does
        out["steps"] += 1
        if info["shield"]["overridden"]:
            out["overrides"] += 1
            if not true_route_over:
                out["route_only"] += 1
                out["lanes"].update(cut)
        done = term or trunc
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", type=Path, required=True)
    ap.add_argument("--oracle", type=Path, default=None)
    ap.add_argument("--env", default="intersection-v2")
    args = ap.parse_args()
    from hmhs.app.shield import POLICIES, _shield

    est, ora = rows(args.estimator, "estimator"), rows(args.oracle or args.estimator, "oracle")
    env = _shield("estimator", args.env)
    ok = lambda r: r["arrived"] and not r["crashed"]  # noqa: E731
    for policy in POLICIES:
        keys = sorted(k for k in est if k[0] == policy and k in ora)
        assert all(est[k]["seed"] == ora[k]["seed"] for k in keys), "not the same episodes"
        lost = [k for k in keys if ok(ora[k]) and not ok(est[k])]
        tot = collections.Counter()
        lanes: collections.Counter = collections.Counter()
        hit = 0
        for k in lost:
            r = replay(env, policy, est[k]["seed"])
            assert r["overrides"] == est[k]["overrides"], (k, r["overrides"], est[k]["overrides"])
            tot.update({"steps": r["steps"], "overrides": r["overrides"], "route_only": r["route_only"]})
            lanes.update(r["lanes"])
            hit += r["route_only"] > 0
        incoming = sum(n for lane, n in lanes.items() if lane.startswith("o"))
        print(f"\n{policy}: {len(keys)} paired episodes; oracle arrives crash-free and the estimator "
              f"does not in {len(lost)}")
        print("| steps | estimator overrides | not made with the true routes | episodes with one |"
              " cut drivers on their incoming lane |")
        print("|---|---|---|---|---|")
        share = tot["route_only"] / max(tot["overrides"], 1)
        print(f"| {tot['steps']} | {tot['overrides']} | {tot['route_only']} ({share:.0%}) |"
              f" {hit} of {len(lost)} | {incoming} of {sum(lanes.values())} |")
        print("lanes of the cut drivers:", dict(lanes.most_common()))
    env.close()


if __name__ == "__main__":
    main()
