"""Scene campaigns and falsification at full size: N = 2 and 3, 1e4 episodes x 600 steps.

Runs, with fixed seeds, and prints one JSON line per result (plus the machine load):

- ``campaign four-way``: the four-way scene (3 agents), supervisors estimator, oracle, none and
  the negative control ignore:westbound; collisions, wall and CPU seconds;
- ``campaign random-N``: random scenes (``hmhs.scenes.random_scene(seed, N)``), N = 2 and 3;
- ``falsify``: the falsifier (corners, Sobol, differential evolution; adversarial agents and
  switch times) on the estimator supervisor and on ignore:<agent> (stops at the first hit);
- ``throughput``: the four-way campaign with the estimator alone (the throughput benchmark:
  1e4 episodes x 600 steps), wall and CPU seconds.

Usage: ``python benchmarks/bench_scene_campaign.py [all|campaign|falsify|throughput]
[--episodes N] [--workers W]``. The machine is shared: record ``uptime`` with every number
(printed), and compare CPU seconds, which do not depend on the other processes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time


def load() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:  # pragma: no cover
        return f"loadavg {os.getloadavg()}"


def emit(kind: str, **data) -> None:
    print(json.dumps({"kind": kind, "load": load(), **data}), flush=True)


def random_model(seed: int, n: int):
    from hmhs.campaign.core import CampaignScene
    from hmhs.scenes import random_scene

    scene = random_scene(seed, n)
    first = min(z.ego[0] for _, z in scene.zones)
    positions = [(0.0, max(1.0, first - 20.0))]
    speeds = [(5.0, 25.0)]
    for a in scene.agents:
        positions.append((0.0, a.zones[0].agent[0] - 10.0))
        speeds.append((max(2.0, a.dynamics.vmin), a.dynamics.vmax))
    return CampaignScene(scene, tuple(positions), tuple(speeds))


def campaign(name: str, model, episodes: int, supervisors, workers: int, seed: int = 11) -> None:
    from hmhs.campaign.runner import CampaignSpec, run_campaign

    spec = CampaignSpec(episodes=episodes, seed=seed, chunk_size=2000, duration=60.0,
                        supervisors=supervisors, params=model)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_campaign(spec, workers=workers)
    m = res.metrics
    emit("campaign", scene=name, agents=model.scene.n_agents, episodes=episodes, steps=spec.steps,
         seed=seed, workers=workers, wall_s=round(time.perf_counter() - t0, 1),
         cpu_s=m["campaign"]["cpu_seconds"], this_process_cpu_s=round(time.process_time() - c0, 1),
         supervisors={k: {"collisions": v["collisions"], "safe_starts": v["safe_start_episodes"],
                          "upper95": v["collision_rate_upper95"],
                          "override_episode_share": round(v["override_episode_share"], 4),
                          "mean_abs_u_minus_ud": round(v["mean_abs_u_minus_ud"], 5),
                          "min_separation": v["min_separation"]["min"],
                          "violation_steps": (v["estimator"] or {}).get("violation_steps")}
                      for k, v in m["supervisors"].items()})


def falsification(name: str, model, supervisor: str, seed: int = 5, stop: bool = False,
                  corners: int = 2048, sobol: int = 2048, de_maxiter: int = 10) -> None:
    from hmhs.campaign.falsify import FalsificationSpec, falsify

    spec = FalsificationSpec(supervisor=supervisor, horizon=40.0, segments=6, corners=corners,
                             sobol=sobol, de_popsize=4, de_maxiter=de_maxiter, seed=seed,
                             stop_at_first=stop, params=model, batch=1024)
    r = falsify(spec)
    emit("falsify", scene=name, agents=model.scene.n_agents, supervisor=supervisor, seed=seed,
         evaluations=r.evaluations, collisions=r.collisions, found=r.found,
         first_collision_evaluation=r.first_collision_evaluation,
         best_objective=r.best_objective, seconds=round(r.seconds, 1),
         stages=[{k: s[k] for k in ("stage", "evaluations", "collisions")} for s in r.stages])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="all", choices=["all", "campaign", "falsify", "throughput"])
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=0)
    args = ap.parse_args()
    from hmhs.examples import four_way as fw

    fourway = fw.campaign_model()
    if args.what in ("all", "throughput"):
        campaign("four-way", fourway, args.episodes, ("estimator",), args.workers)
    if args.what in ("all", "campaign"):
        campaign("four-way", fourway, args.episodes,
                 ("none", "estimator", "oracle", "ignore:westbound"), args.workers)
        for n in (2, 3):
            model = random_model(100 + n, n)
            campaign(f"random-{100 + n}-{n}", model, args.episodes,
                     ("none", "estimator", f"ignore:{model.scene.agents[-1].name}"), args.workers)
    if args.what in ("all", "falsify"):
        falsification("four-way", fourway, "estimator")
        for a in fourway.scene.agents:
            falsification("four-way", fourway, f"ignore:{a.name}", stop=True)
        model = random_model(102, 2)
        falsification("random-102-2", model, "estimator")
        falsification("random-102-2", model, f"ignore:{model.scene.agents[0].name}", stop=True)


if __name__ == "__main__":
    main()
