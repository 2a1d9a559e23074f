"""Campaign benchmark and full-size validation run (prints tables; nothing is asserted on time).

Usage (no command: ``throughput`` with its defaults)::

    python benchmarks/bench_campaign.py
    python benchmarks/bench_campaign.py throughput [--episodes 100000] [--workers 2]
    python benchmarks/bench_campaign.py validate [--episodes 100000] [--out runs/validation]

``throughput``: wall time of 1e5 episodes x 600 steps per supervisor on a LocalCluster of
``--workers`` process workers (target on 2 cores: <= 60 s for one supervisor), plus the time of
the first chunk in process (JIT and model set-up included) for reference.

``validate``: the validation campaign: all supervisors on the same >= 1e5 episodes with 1 and 2
process workers (metrics compared for identity), then the falsifier with its full budget for every
supervisor and the two negative controls. Writes metrics.json, falsification.json, the figures and
a Markdown table to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{cpu}, {os.cpu_count()} cores, Python {sys.version.split()[0]}"


def throughput(args: argparse.Namespace) -> None:
    from hmhs.campaign import CampaignSpec, run_campaign, run_chunk

    names = args.supervisor.split(",") if args.supervisor != "all" else \
        ["none", "unaware", "estimator", "set-membership", "oracle"]
    warm = CampaignSpec(params=PAPER, episodes=args.chunk_size, chunk_size=args.chunk_size, seed=args.seed,
                        supervisors=tuple(names))
    t = time.perf_counter()
    run_chunk(warm, 0)
    first = time.perf_counter() - t
    rows = []
    for name in names:
        spec = CampaignSpec(params=PAPER, episodes=args.episodes, chunk_size=args.chunk_size, seed=args.seed,
                            supervisors=(name,))
        t = time.perf_counter()
        res = run_campaign(spec, workers=args.workers, progress=False)
        wall = time.perf_counter() - t
        eps = args.episodes * spec.steps / wall
        rows.append((name, args.episodes, spec.steps, args.workers, wall, eps,
                     res.metrics["campaign"]["cpu_seconds"], res.metrics["supervisors"][name]["collisions"]))
    print(f"machine: {_machine()}; seed {args.seed}; chunk {args.chunk_size}; "
          f"in-process warm-up chunk (all selected supervisors): {first:.1f} s")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    print("| supervisor | episodes | steps | workers | wall (s) | episode-steps/s | worker CPU (s) "
          "| CPU / workers (s) | collisions |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.1f} | {r[5]:.3g} | {r[6]:.1f} | "
              f"{r[6] / max(r[3], 1):.1f} | {r[7]} |")


def validate(args: argparse.Namespace) -> None:
    from hmhs.app import campaign_report as report
    from hmhs.campaign import CampaignSpec, run_campaign
    from hmhs.campaign.falsify import FalsificationSpec, falsify

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = CampaignSpec(params=PAPER, episodes=args.episodes, chunk_size=args.chunk_size, seed=args.seed)
    print(f"machine: {_machine()}; campaign seed {args.seed}; {spec.chunks} chunks of {args.chunk_size}",
          flush=True)
    runs = {}
    for workers in args.workers:
        t = time.perf_counter()
        runs[workers] = run_campaign(spec, workers=workers, progress=True)
        print(f"{workers} worker(s): {time.perf_counter() - t:.1f} s", flush=True)
    ref = runs[args.workers[0]]
    identical = True
    for w, r in runs.items():
        for name in spec.supervisors:
            for k, v in ref.results[name].items():
                identical &= bool(np.array_equal(v, r.results[name][k], equal_nan=True))
        a, b = dict(ref.metrics), dict(r.metrics)
        a["campaign"], b["campaign"] = {}, {}
        identical &= json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
        print(f"workers {args.workers[0]} vs {w}: per-episode arrays and metrics identical: {identical}")
    metrics = ref.metrics
    metrics["campaign"]["identical_across_workers"] = {str(w): identical for w in runs}
    metrics["campaign"]["wall_seconds_by_workers"] = {str(w): r.seconds for w, r in runs.items()}
    report.write_json(out / "metrics.json", metrics)
    report.campaign_figures(ref, out)
    rows = report.campaign_rows(metrics)
    report.print_table(report.campaign_rows(metrics, compact=True), caption=report.COMPACT_KEY,
                       title=f"{args.episodes} episodes, seed {args.seed}")
    for line in report.restrictiveness_lines(metrics):
        print(line)
    (out / "table.md").write_text(report.markdown_table(rows) + "\n")

    fals = []
    jobs = [("none", 1.0, True)] + [(s, 1.0, False) for s in spec.supervisors if s != "none"]
    jobs += [(s, 1.5, True) for s in spec.supervisors if s != "none"]
    for name, scale, stop in jobs:
        fs = FalsificationSpec(params=PAPER, supervisor=name, disturbance_scale=scale, corners=args.corners,
                               sobol=args.sobol, de_popsize=args.de_popsize, de_maxiter=args.de_maxiter,
                               seed=args.seed, stop_at_first=stop)
        r = falsify(fs).to_dict()
        fals.append(r)
        print(f"falsify {name} x{scale:g}: {r['evaluations']} evals, {r['collisions']} collisions, "
              f"first at {r['first_collision_evaluation']} ({r['first_collision_seconds']}), "
              f"best {r['best_objective']:.4g}, {r['seconds']:.1f} s", flush=True)
    report.write_json(out / "falsification.json", {"seed": args.seed, "results": fals})
    report.falsification_figure(fals, out)
    frows = report.falsification_rows(fals)
    report.print_table(frows, title="falsification")
    with open(out / "table.md", "a") as fh:
        fh.write("\n" + report.markdown_table(frows) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("throughput")
    t.add_argument("--episodes", type=int, default=100_000)
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--chunk-size", type=int, default=5000)
    t.add_argument("--supervisor", default="estimator")
    t.add_argument("--seed", type=int, default=0)
    v = sub.add_parser("validate")
    v.add_argument("--episodes", type=int, default=100_000)
    v.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    v.add_argument("--chunk-size", type=int, default=5000)
    v.add_argument("--seed", type=int, default=20261213)
    v.add_argument("--out", default="runs/validation")
    v.add_argument("--corners", type=int, default=4096)
    v.add_argument("--sobol", type=int, default=16384)
    v.add_argument("--de-popsize", type=int, default=10)
    v.add_argument("--de-maxiter", type=int, default=40)
    argv = sys.argv[1:]
    if not argv:
        print("no command given: running `throughput` with its defaults (see --help)", flush=True)
        argv = ["throughput"]
    args = ap.parse_args(argv)
    throughput(args) if args.cmd == "throughput" else validate(args)


if __name__ == "__main__":
    main()
