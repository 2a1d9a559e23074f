"""Cost of persisting campaign chunks (hmhs.campaign.store); prints tables, asserts nothing on time.

Usage::

    python benchmarks/bench_store.py [--episodes 100000] [--workers 2] [--repeats 2]
                                     [--supervisor estimator] [--folder /tmp/bench-store]

1. Throughput, with and without persistence, measured in the same run and alternating
   (without, with, without, with, ...) so that both see the same machine load: the campaign of
   ``--episodes`` x 600 steps of one supervisor on a LocalCluster of ``--workers`` process
   workers (cluster start included, as in ``bench_campaign.py throughput``). The load average is
   recorded before and after every run; the metrics of all runs must be identical.
2. The persisting work itself, in this process: per chunk of 5000 episodes, the time to
   serialise it (Parquet, zstd), write, fsync and rename it, its size on disk, and the time to
   read every chunk back (what the final metrics are computed from).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model


def _load() -> float:
    return os.getloadavg()[0]


def _comparable(metrics: dict) -> str:
    m = json.loads(json.dumps(metrics))
    for key in ("seconds", "chunk_seconds", "cpu_seconds", "store"):
        m["campaign"].pop(key, None)
    return json.dumps(m, sort_keys=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100000)
    ap.add_argument("--chunk-size", type=int, default=5000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--supervisor", default="estimator")
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument("--folder", default=None, help="Where the stores go (default: a temp folder).")
    args = ap.parse_args()

    from hmhs.campaign import CampaignSpec, run_campaign, run_chunk
    from hmhs.campaign.runner import campaign_store
    from hmhs.campaign.store import open_store

    spec = CampaignSpec(params=PAPER, episodes=args.episodes, chunk_size=args.chunk_size, seed=args.seed,
                        supervisors=(args.supervisor,))
    base = Path(args.folder or tempfile.mkdtemp(prefix="bench-store-"))
    base.mkdir(parents=True, exist_ok=True)
    print(f"{spec.episodes} episodes x {spec.steps} steps, {spec.chunks} chunks of {spec.chunk_size}, "
          f"supervisor {args.supervisor}, {args.workers} process workers, seed {args.seed}, "
          f"{os.cpu_count()} cores; stores under {base}", flush=True)

    rows, seen = [], set()
    for r in range(args.repeats):
        for persist in (False, True):
            folder = base / f"run{r}"
            shutil.rmtree(folder, ignore_errors=True)
            load0 = _load()
            t = time.perf_counter()
            if persist:
                with campaign_store(spec, folder) as store:
                    res = run_campaign(spec, workers=args.workers, store=store)
            else:
                res = run_campaign(spec, workers=args.workers)
            wall = time.perf_counter() - t
            rows.append((r, persist, wall, res.metrics["campaign"]["cpu_seconds"], load0, _load()))
            seen.add(_comparable(res.metrics))
            print(f"  repeat {r} {'with' if persist else 'without'} persistence: {wall:.1f} s "
                  f"(load {load0:.1f} -> {_load():.1f})", flush=True)

    print("\n| repeat | persistence | wall (s) | worker CPU (s) | load before | load after |")
    print("|---|---|---|---|---|---|")
    for r, persist, wall, cpu, l0, l1 in rows:
        print(f"| {r} | {'yes' if persist else 'no'} | {wall:.1f} | {cpu:.1f} | {l0:.1f} | {l1:.1f} |")
    with_ = [w for _, p, w, *_ in rows if p]
    without = [w for _, p, w, *_ in rows if not p]
    ratio = statistics.median(with_) / statistics.median(without)
    a, b = statistics.median(without), statistics.median(with_)
    print(f"\nmedian wall: without {a:.1f} s, with {b:.1f} s, ratio {ratio:.3f}; "
          f"metrics identical across all runs: {len(seen) == 1}")

    # 2. the persisting work alone (one chunk computed in process, written and read back)
    chunk = run_chunk(spec, 0)
    folder = base / "single"
    shutil.rmtree(folder, ignore_errors=True)
    writes = []
    with open_store(folder, spec, kind="bench", chunks=spec.chunks) as store:
        for i in range(spec.chunks):
            t = time.perf_counter()
            store.write(i, chunk)
            writes.append(time.perf_counter() - t)
        size = store.path(0).stat().st_size
        t = time.perf_counter()
        store.read_all()
        read = time.perf_counter() - t
    print(f"\nper chunk of {spec.chunk_size} episodes ({args.supervisor}): compute {chunk['seconds']:.2f} s "
          f"wall / {chunk['cpu_seconds']:.2f} s CPU in process; write (Parquet zstd + fsync + rename) "
          f"median {statistics.median(writes) * 1e3:.1f} ms, max {max(writes) * 1e3:.1f} ms; "
          f"{size / 1e6:.2f} MB on disk; read all {spec.chunks} chunks back {read:.2f} s; "
          f"write / compute CPU = {statistics.median(writes) / chunk['cpu_seconds']:.2e}; load {_load():.1f}")
    if args.folder is None:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
