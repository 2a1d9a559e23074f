"""Command output folders (hmhs.app.runs): --resume, Ctrl-C, provenance.json, refusals.

Real processes and signals: the CLI runs in a subprocess started with SIGINT *ignored* (what a
non-interactive shell does to a background job, the cause of the "Ctrl-C ignored for > 40 s"
measurement of issue 15), and SIGINT is sent to it by process id. Seeds are fixed and printed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hmhs import provenance

SEED = 7
EVAL = ["evaluate", "intersection", "--episodes", "100", "--chunk-size", "20", "--duration", "8",
        "--seed", str(SEED), "--no-progress"]
FALS = ["falsify", "intersection", "--supervisor", "estimator", "--corners", "64", "--sobol", "64",
        "--de-popsize", "2", "--de-maxiter", "3", "--horizon", "20", "--seed", str(SEED)]


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmhs", *args], capture_output=True, text=True,
                          timeout=300, **kw)


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hmhs", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_ignore_sigint)


def _interrupt_after(proc: subprocess.Popen, folder: Path, pattern: str, n: int) -> tuple[str, str, float]:
    t0 = time.monotonic()
    while len(list(folder.glob(pattern))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 200, "no chunks stored"
        time.sleep(0.02)
    t = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return out, err, time.monotonic() - t


def comparable_metrics(path: Path) -> str:
    m = json.loads(path.read_text())
    for key in ("seconds", "chunk_seconds", "cpu_seconds", "store"):
        m["campaign"].pop(key, None)
    return json.dumps(m, sort_keys=True)


def comparable_falsification(path: Path) -> str:
    data = json.loads(path.read_text())
    for r in data["results"]:
        r.pop("seconds")
        r.pop("first_collision_seconds")
        for s in r["stages"]:
            s.pop("seconds")
    return json.dumps(data, sort_keys=True)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    print(f"campaign seed {SEED}")
    folder = tmp_path_factory.mktemp("ref")
    done = _cli(*EVAL, "--out", str(folder / "eval"))
    assert done.returncode == 0, done.stderr
    done = _cli(*FALS, "--out", str(folder / "fals"))
    assert done.returncode == 0, done.stderr
    return folder


def test_evaluate_interrupted_by_sigint_then_resumed_is_bit_identical(tmp_path, uninterrupted):
    out = tmp_path / "eval"
    proc = _start(*EVAL, "--out", str(out))
    _, err, latency = _interrupt_after(proc, out / "chunks", "chunk-*.parquet", 2)
    print(f"evaluate: SIGINT (started with SIGINT ignored) -> exit in {latency:.2f} s")
    assert proc.returncode == 130, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("interrupted: ") and "of 5 chunks stored in" in line
    assert line.endswith("--resume") and "resume with: hmhs evaluate intersection" in line
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["status"] == "interrupted" and prov["ended"] is not None
    assert not (out / "metrics.json").exists()
    # without --resume the interrupted run is not discarded
    again = _cli(*EVAL, "--out", str(out))
    assert again.returncode == 2 and "interrupted campaign run" in again.stderr and "--resume" in again.stderr
    assert again.stderr.count("\n") == 1
    # another specification is refused, naming the field
    other = _cli(*EVAL[:-3], "--seed", str(SEED + 1), "--no-progress", "--out", str(out), "--resume")
    assert other.returncode == 2 and other.stderr.count("\n") == 1
    assert f"seed is {SEED} there, {SEED + 1} here" in other.stderr
    done = _cli(*EVAL, "--out", str(out), "--resume")
    assert done.returncode == 0, done.stderr
    assert "resuming" in done.stdout
    ref = uninterrupted / "eval" / "metrics.json"
    assert comparable_metrics(out / "metrics.json") == comparable_metrics(ref)
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["status"] == "completed" and [a["status"] for a in prov["attempts"]] == ["interrupted"]
    # a finished folder may be run again without --resume (replaced, same results)
    rerun = _cli(*EVAL, "--out", str(out))
    assert rerun.returncode == 0, rerun.stderr


def test_falsify_interrupted_by_sigint_then_resumed_is_identical(tmp_path, uninterrupted):
    out = tmp_path / "fals"
    proc = _start(*FALS, "--out", str(out))
    _, err, latency = _interrupt_after(proc, out / "chunks" / "job1-estimator-x1", "chunk-*.parquet", 2)
    print(f"falsify: SIGINT -> exit in {latency:.2f} s")
    assert proc.returncode == 130, err
    assert "resume with: hmhs falsify intersection" in err
    done = _cli(*FALS, "--out", str(out), "--resume")
    assert done.returncode == 0, done.stderr
    assert comparable_falsification(out / "falsification.json") == comparable_falsification(
        uninterrupted / "fals" / "falsification.json")


def test_provenance_of_every_output_folder(tmp_path, uninterrupted):
    prov = json.loads((uninterrupted / "eval" / "provenance.json").read_text())
    assert prov["format"] == provenance.FORMAT and prov["command"] == "evaluate"
    assert prov["status"] == "completed" and prov["started"] < prov["ended"]
    assert prov["parameters"]["seed"] == SEED and prov["parameters"]["params"]["d_bar"] == 0.4
    assert prov["seeds"]["campaign"] == SEED and len(prov["seeds"]["chunks"]) == 5
    assert prov["hmhs"]["version"] and prov["packages"]["numpy"] and prov["packages"]["pyarrow"]
    assert prov["python"]["version"] == ".".join(map(str, sys.version_info[:3]))
    assert prov["machine"]["cpu_count"] >= 1 and "metrics.json" in prov["outputs"]
    fals = json.loads((uninterrupted / "fals" / "provenance.json").read_text())
    assert fals["command"] == "falsify" and "job1-estimator-x1" in fals["parameters"]
    run = _cli("run", "intersection", "--out", str(tmp_path / "run"), "--no-figures", "--duration", "5")
    assert run.returncode == 0, run.stderr
    rec = json.loads((tmp_path / "run" / "provenance.json").read_text())
    assert rec["command"] == "run intersection" and rec["status"] == "completed"
    assert rec["parameters"]["seed"] == 0 and rec["parameters"]["params"]["dt"] == 0.1


def test_code_version_names_the_checkout_commit():
    info = provenance.code_version()
    top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=Path(provenance.__file__).parent,
                         capture_output=True, text=True)
    if top.returncode != 0:
        assert info["commit"] is None
        return
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=top.stdout.strip(), capture_output=True,
                          text=True).stdout.strip()
    assert info["commit"] == head and isinstance(info["dirty"], bool)


def test_listen_must_be_a_host_without_port():
    from hmhs.campaign.runner import check_listen
    from hmhs.errors import ConfigError

    for good in ("127.0.0.1", "localhost", "0.0.0.0", "[::1]"):
        check_listen(good)
    for bad in ("127.0.0.1:80", "tcp://127.0.0.1", "", " ", None):
        with pytest.raises(ConfigError, match="listen"):
            check_listen(bad)
