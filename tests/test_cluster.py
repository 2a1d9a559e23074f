"""A real Dask cluster and the network exposure of the LocalCluster hmhs starts.

``dask scheduler`` and two ``dask worker`` processes (no nanny, one thread each) are started as
separate processes on 127.0.0.1 (free ports); ``hmhs evaluate --scheduler`` runs a campaign on
them while one worker is killed by its process id (SIGKILL) mid-run, and, in a second run,
while the command itself gets a SIGINT by its pid, then resumes. The per-episode arrays and
metrics must equal those of an in-process run with the same seed, bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from hmhs import config
from hmhs.campaign import run_campaign
from hmhs.campaign.runner import campaign_store, local_cluster

SEED = 11
ARGS = ["--episodes", "160", "--chunk-size", "20", "--duration", "10", "--seed", str(SEED)]


def _spec():
    from hmhs.app.evaluate import campaign_spec

    model = config.load(config.example_path("intersection"))
    return campaign_spec(model, episodes=160, chunk_size=20, duration=10.0, seed=SEED)


def comparable(metrics: dict) -> str:
    m = json.loads(json.dumps(metrics))
    for key in ("seconds", "chunk_seconds", "cpu_seconds", "store"):
        m["campaign"].pop(key, None)
    return json.dumps(m, sort_keys=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def reference():
    print(f"campaign seed {SEED}")
    return run_campaign(_spec())


@pytest.fixture
def dask_cluster(tmp_path):
    """(scheduler address, [worker Popen, worker Popen]); every process is ended afterwards."""
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
         "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        workers = [
            subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--no-nanny", "--nthreads", "1",
                 "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{k}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
            for k in range(2)
        ]
        procs += workers
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address, workers
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=30)


def _hmhs(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hmhs", "evaluate", "intersection", *ARGS, "--no-progress",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_chunks(folder: Path, n: int, proc: subprocess.Popen) -> int:
    t0 = time.monotonic()
    while True:
        have = len(list(folder.glob("chunk-*.parquet"))) if folder.exists() else 0
        if have >= n:
            return have
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 240, f"fewer than {n} chunks stored"
        time.sleep(0.02)


def _stored_metrics(folder: Path):
    spec = _spec()
    with campaign_store(spec, folder / "chunks", resume=True) as store:
        assert store.missing() == []
        return run_campaign(spec, store=store)  # reads every chunk back, computes nothing


def test_worker_killed_mid_campaign_then_cli_interrupted_and_resumed(tmp_path, dask_cluster, reference):
    address, workers = dask_cluster
    # 1. a worker dies (SIGKILL by pid) after the first stored chunk: its chunks are recomputed
    out = tmp_path / "killed"
    proc = _hmhs("--scheduler", address, "--out", str(out))
    have = _wait_chunks(out / "chunks", 1, proc)
    os.kill(workers[0].pid, signal.SIGKILL)
    workers[0].wait(timeout=30)
    print(f"killed worker pid {workers[0].pid} with {have} of 8 chunks stored")
    assert have < 8
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    res = _stored_metrics(out)
    assert comparable(res.metrics) == comparable(reference.metrics)
    for name in reference.spec.supervisors:
        for k, v in reference.results[name].items():
            assert v.tobytes() == res.results[name][k].tobytes(), (name, k)
    # 2. the command gets SIGINT by its pid on the (remaining) cluster: quick, consistent, resumable
    out = tmp_path / "interrupted"
    proc = _hmhs("--scheduler", address, "--out", str(out))
    _wait_chunks(out / "chunks", 2, proc)
    t = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    print(f"SIGINT on the cluster: exit in {time.monotonic() - t:.2f} s")
    assert proc.returncode == 130, err
    assert "resume with: hmhs evaluate intersection" in err and err.strip().endswith("--resume")
    proc = _hmhs("--scheduler", address, "--out", str(out), "--resume")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert comparable(_stored_metrics(out).metrics) == comparable(reference.metrics)


def _listening(procs: list[psutil.Process]) -> set[tuple[str, int]]:
    found = set()
    for p in procs:
        for c in p.net_connections(kind="inet"):
            if c.status == psutil.CONN_LISTEN:
                found.add((c.laddr.ip, c.laddr.port))
    return found


@pytest.mark.parametrize("listen", ["127.0.0.1", "0.0.0.0"])
def test_local_cluster_listens_where_asked(listen):
    """Default: scheduler, workers and dashboard on 127.0.0.1 only; 0.0.0.0 only when asked."""
    me = psutil.Process()
    before = _listening([me])
    cluster = local_cluster(2, processes=True, listen=listen)
    try:
        procs = [me, *me.children(recursive=True)]
        assert len(procs) >= 3  # this process and two worker processes
        sockets = _listening(procs) - before
        dashboard = int(cluster.dashboard_link.split(":")[-1].split("/")[0])
        scheduler = int(cluster.scheduler_address.rsplit(":", 1)[1])
        print(f"listen={listen}: {sorted(sockets)}")
        ports = {port for _, port in sockets}
        assert {dashboard, scheduler} <= ports
        assert {ip for ip, _ in sockets} == {listen}
    finally:
        cluster.close()
