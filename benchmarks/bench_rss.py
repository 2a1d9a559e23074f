"""Cost per decision: RSS (ad-rss 5.0 through hmhs.integrations.rss) beside hmhs's scene
supervisor, on the same states, in one run (prints a table; nothing is asserted on time).

Usage::

    python benchmarks/bench_rss.py [--states 2000] [--seed 0] [--repeat 3]

States: the four-way scene (``hmhs.examples.four_way``), every vehicle 0-40 m before its
conflict zone at a speed drawn from its campaign box, so that every zone is live (three RSS
constellations per decision; hmhs checks three zones). Each supervisor decides every state
once per repeat:

- ``hmhs decide``: ``Scene.supervisor().decide(estimate, x, u_d)``, one call per state, at the
  initial joint estimate ({a,b,c} for each agent: the most constraining estimate);
- ``hmhs decide_batch``: the vectorised call the closed loop makes (all states at once);
- ``rss decide``: ``RssSupervisor.decide``, one call per state (building the world model,
  ``RssCheck.calculateProperResponse``, clipping);
- ``rss decide_batch``: the closed loop's call (one ``RssCheck`` per episode);
- ``rss calculateProperResponse only``: the library call alone on world models built
  beforehand (what is left when the world model comes from elsewhere).

The best of ``--repeat`` repeats is reported per supervisor (microseconds per decision).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

import numpy as np


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{cpu}, {os.cpu_count()} cores, Python {sys.version.split()[0]}"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def states(scene, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` states with every vehicle 0-40 m before its zone."""
    from hmhs.examples import four_way as fw

    speeds = fw.model().spec.campaign.speeds
    x = np.empty((n, scene.state_dim))
    ego_lo = min(z.ego[0] for _, z in scene.zones)
    x[:, 0] = ego_lo - rng.uniform(0.0, 40.0, n)
    x[:, 1] = rng.uniform(*speeds[0], n)
    for i, a in enumerate(scene.agents):
        lo = min(z.agent[0] for z in a.zones)
        x[:, 2 + 2 * i] = lo - rng.uniform(0.0, 40.0, n)
        x[:, 3 + 2 * i] = rng.uniform(*speeds[i + 1], n)
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from hmhs.examples import four_way as fw
    from hmhs.integrations.rss import RssSupervisor

    scene = fw.scene()
    rng = np.random.default_rng(args.seed)
    x = states(scene, args.states, rng)
    ud = rng.uniform(-1.0, 1.5, args.states)
    sup = scene.supervisor()
    est = scene.initial_estimate
    e_idx = np.zeros((args.states, scene.n_agents), dtype=np.int64)
    for i, e in enumerate(scene.estimators):
        e_idx[:, i] = e.modes.index(est[i])
    sup.decide(est, x[0], ud[0])  # JIT compilation outside the timing
    sup.decide_batch(e_idx[:2], x[:2], ud[:2])

    def hmhs_single() -> np.ndarray:
        return np.array([sup.decide(est, x[j], ud[j]).u for j in range(args.states)])

    def hmhs_batch() -> np.ndarray:
        return sup.decide_batch(e_idx, x, ud)[0]

    def rss_single() -> np.ndarray:
        r = RssSupervisor(scene)
        out = np.empty(args.states)
        for j in range(args.states):
            r.reset(1)  # each state a first decision, as in the batch
            out[j] = r.decide(None, x[j], ud[j]).u
        return out

    def rss_batch() -> np.ndarray:
        r = RssSupervisor(scene)
        return r.decide_batch(e_idx, x, ud)[0]

    def rss_library_only() -> np.ndarray:
        r = RssSupervisor(scene)
        ad = r.world.ad
        models = [r.world.world_model(1, r.constellations(x[j])[0]) for j in range(args.states)]
        checks = [ad.rss.core.RssCheck() for _ in range(args.states)]
        resp = ad.rss.state.ProperResponse()
        t = time.perf_counter()
        for j in range(args.states):
            checks[j].calculateProperResponse(models[j], resp)
        library_seconds.append(time.perf_counter() - t)
        return ud

    library_seconds: list[float] = []
    rows = []
    results = {}
    for name, fn in (("hmhs decide", hmhs_single), ("hmhs decide_batch", hmhs_batch),
                     ("rss decide", rss_single), ("rss decide_batch", rss_batch)):
        best = np.inf
        for _ in range(args.repeat):
            t = time.perf_counter()
            u = fn()
            best = min(best, time.perf_counter() - t)
        results[name] = u
        rows.append((name, 1e6 * best / args.states, float(np.mean(u != ud))))
    for _ in range(args.repeat):
        rss_library_only()
    rows.append(("rss calculateProperResponse only", 1e6 * min(library_seconds) / args.states, float("nan")))
    assert np.array_equal(results["hmhs decide"], results["hmhs decide_batch"])
    assert np.array_equal(results["rss decide"], results["rss decide_batch"])
    print(f"machine: {_machine()}; commit {_commit()}; seed {args.seed}; {args.states} states "
          f"(four-way, every vehicle 0-40 m before its zone); best of {args.repeat}; "
          f"load average {os.getloadavg()[0]:.2f}")
    print("| supervisor | µs per decision | share overridden |")
    print("|---|---|---|")
    for name, us, share in rows:
        print(f"| {name} | {us:.1f} | {'-' if share != share else format(share, '.3f')} |")


if __name__ == "__main__":
    main()
