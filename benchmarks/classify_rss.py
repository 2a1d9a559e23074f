"""Why RSS collides: the rss supervisor's collisions of a campaign, classified.

Usage::

    python benchmarks/classify_rss.py [--example four-way] [--episodes 2000] [--seed 0]
                                      [--chunk-size 2000] [--duration 60] [--vehicle-length 0]
                                      [--other-response-time DT] [--priority AGENT=PRIO ...]

It draws the campaign's episodes exactly as ``hmhs evaluate EXAMPLE --episodes N --seed S
--chunk-size C --duration D`` does (``EXAMPLE``: ``four-way`` or ``intersection``, the shipped
scenario files; chunk i from ``chunk_seed(S, i)``), runs the ``rss``
supervisor on them with a trace of RSS's state per step, and classifies every collision of an
episode that starts outside hmhs's capture set by RSS's state of the colliding zone at the
collision step:

- ``dangerous at the first decision``: RSS had no earlier safe state for the zone (its
  guarantee assumes the situation started safe);
- ``ego brakes as RSS demands; the other does not``: RSS's response is to brake and the ego
  brakes; the human driver keeps its mode (RSS assumes it brakes after its response time:
  outside RSS's assumptions, the other is responsible);
- ``ego brakes as RSS demands but cannot stop (at vmin > 0)``: the same, with the ego already
  at its lowest speed ``vmin > 0`` (RSS plans a stop the vehicle cannot make);
- ``duty on the other``: dangerous, but RSS lets the ego go (an earlier safe state puts the
  duty to brake on the other vehicle);
- ``judged safe: <rule>``: RSS found the zone safe at that step; ``<rule>`` is the library's
  evaluator (e.g. ``IntersectionOtherInFront``: the other is nearer its entry and RSS checks a
  same-lane following distance behind it, which on crossing paths does not keep the ego out
  of the zone while the other is in it).

Prints a Markdown table (and the machine, commit, load); writes nothing.
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--example", default="four-way")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk-size", type=int, default=2000)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--vehicle-length", type=float, default=0.0)
    ap.add_argument("--other-response-time", type=float, default=None)
    ap.add_argument("--priority", action="append", default=[], metavar="AGENT=same|ego|object",
                    help="RSS priority of one agent (repeatable; default same for every agent)")
    args = ap.parse_args()
    priorities = dict(p.split("=", 1) for p in args.priority) or None

    from hmhs import config
    from hmhs.app.evaluate import campaign_spec
    from hmhs.campaign.core import ModelContext, model_context
    from hmhs.campaign.episodes import desired_input, sample_episodes
    from hmhs.campaign.runner import chunk_seed
    from hmhs.integrations.rss import RssSupervisor
    from hmhs.simulate import SceneScenario, simulate_scene

    class Traced(RssSupervisor):
        """Records RSS's state of every constellation per decision (``trace``, ``first``)."""

        trace: list = []
        first: list = []

        def decide_batch(self, estimate_index, states, u_desired):
            x = np.asarray(states, dtype=float)
            if x.shape[0] != self.batch:
                self.reset(x.shape[0])
            ud = np.asarray(u_desired, dtype=float)
            u = ud.copy()
            for j in range(x.shape[0]):
                r = self.restriction(x[j], j)
                u[j] = min(max(ud[j], r.u_low), r.u_high)
                k = int(self._time[j])
                for st in r.states:
                    self.first[j].setdefault(st.zone, st.is_safe)
                    self.trace[j][(k, st.zone)] = (st.is_safe, st.response, st.evaluator, float(x[j, 1]))
            return u, u != ud

    model = config.load(config.example_path(args.example))
    spec = campaign_spec(model, episodes=args.episodes, seed=args.seed, chunk_size=args.chunk_size,
                               duration=args.duration, supervisors="rss")
    params = spec.params
    ctx = model_context(params)
    one = isinstance(ctx, ModelContext)  # the two-vehicle intersection: the paper's scene, N = 1
    sctx = ctx.scene if one else ctx
    scene = sctx.scene
    counts: collections.Counter[str] = collections.Counter()
    total = safe_total = 0
    for index in range(spec.chunks):
        seed = chunk_seed(spec.seed, index)
        n = spec.chunk_sizes()[index]
        batch = sample_episodes(spec.distribution, params, n, spec.steps, np.random.default_rng(seed),
                                ctx.capture_initial)
        safe = ~np.asarray(ctx.capture_initial.contains(batch.initial_state), dtype=bool)
        trace: list[dict[tuple[int, int], tuple]] = [dict() for _ in range(n)]
        first: list[dict[int, bool]] = [dict() for _ in range(n)]
        sup = Traced(scene, priorities, vehicle_length=args.vehicle_length,
                     other_response_time=args.other_response_time)
        sup.trace, sup.first = trace, first
        loop = scene.closed_loop(supervised=True, estimation=False, wrap=lambda _d, s=sup: s)
        dist = batch.w * params.d_bar
        switch = np.asarray(batch.switch_times)
        if one:  # (n, 2) and (n, S): one agent
            switch, dist = switch[:, None, :], np.asarray(dist)[:, None, :]
        sw = [np.ascontiguousarray(switch[:, i, :]) for i in range(scene.n_agents)]
        d_steps = np.ascontiguousarray(np.moveaxis(dist, 2, 0))
        scenario = SceneScenario(
            initial_state=batch.initial_state, switch_times=sw, duration=spec.duration,
            desired_input=desired_input(batch, params, spec.distribution.cruise_gain, params.dt),
            disturbance=lambda t, x, mode, d=d_steps: d[round(t / params.dt)], seed=int(seed))
        res = simulate_scene(loop, scenario, record=False)
        total += n
        safe_total += int(np.sum(safe))
        for j in np.flatnonzero(res.collision & safe):
            zone = int(res.collision_zone[j])
            k = round(float(res.collision_time[j]) / params.dt) + 1  # time index of that decision
            if not first[j].get(zone, True):
                counts["dangerous at the first decision"] += 1
                continue
            entry = trace[j].get((k, zone))
            if entry is None:
                counts["zone not handed to RSS at the collision step"] += 1
                continue
            is_safe, response, evaluator, v0 = entry
            if is_safe:
                counts[f"judged safe: {evaluator}"] += 1
            elif response == "BrakeMin" and v0 <= scene.ego.vmin + 1e-9 and scene.ego.vmin > 0:
                counts["ego brakes as RSS demands but cannot stop (at vmin > 0)"] += 1
            elif response == "BrakeMin":
                counts["ego brakes as RSS demands; the other does not"] += 1
            else:
                counts["duty on the other"] += 1
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"{args.example}, {total} episodes ({safe_total} start outside the capture set), seed {args.seed}, "
          f"chunk {args.chunk_size}, {spec.steps} steps; rss vehicle_length {args.vehicle_length}, "
          f"other_response_time {args.other_response_time or scene.dt}, priorities {priorities or 'same'}; "
          f"commit {commit}; "
          f"load {os.getloadavg()[0]:.2f}")
    print("| RSS collisions, by RSS's state of the colliding zone at the collision step | episodes |")
    print("|---|---|")
    for name, c in counts.most_common():
        print(f"| {name} | {c} |")
    print(f"| total | {sum(counts.values())} |")


if __name__ == "__main__":
    main()
