"""Persisted campaign chunks (hmhs.campaign.store): round trip, atomic writes, refusals, resume.

Faults are real where the machine allows: a full disk is a 64 KiB tmpfs (mounted when the tests
run as root; skipped otherwise) and, everywhere, an OSError(ENOSPC) injected at the one call that
writes bytes (``store._write_bytes``). Interrupts are real SIGINTs sent by process id to a
subprocess running a campaign (tests/_campaign_child.py).
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hmhs.campaign import CampaignSpec, run_campaign
from hmhs.campaign import store as st
from hmhs.campaign.runner import CampaignInterrupted, campaign_store, execute
from hmhs.errors import StoreError
from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

SEED = 20261216
SPEC = CampaignSpec(params=PAPER, episodes=100, chunk_size=20, seed=SEED, duration=8.0)
CHILD = Path(__file__).with_name("_campaign_child.py")


def comparable(metrics: dict) -> str:
    """Metrics without the wall/CPU times and the store record (everything else bit for bit)."""
    m = json.loads(json.dumps(metrics))
    for key in ("seconds", "chunk_seconds", "cpu_seconds", "store"):
        m["campaign"].pop(key, None)
    return json.dumps(m, sort_keys=True)


@pytest.fixture(scope="module")
def reference():
    print(f"campaign seed {SEED}")
    return run_campaign(SPEC)


# --- chunk files ---------------------------------------------------------------------------------


def test_chunk_round_trip_keeps_keys_dtypes_and_bits(tmp_path):
    rng = np.random.default_rng(1)
    x = rng.normal(size=7)
    x[2] = np.nan
    x[3] = np.inf
    chunk = {
        "index": 3, "seed": 2**63 + 5, "seconds": 0.125, "label": "a-b", "none": None,
        "episode": {"state": rng.normal(size=(7, 4)), "profile": rng.integers(0, 5, 7).astype(np.int8),
                    "safe": rng.random(7) < 0.5},
        "results": {"estimator": {"x": x, "n": np.arange(7, dtype=np.int64)}, "empty": {}},
    }
    with st.open_store(tmp_path, {"a": 1}, kind="test", chunks=5) as store:
        store.write(3, chunk)
        back = store.read(3)
        assert store.completed() == [3] and store.missing() == [0, 1, 2, 4]
    assert back["index"] == 3 and back["seed"] == 2**63 + 5 and back["seconds"] == 0.125
    assert back["none"] is None and back["results"]["empty"] == {}
    for path in (("episode", "state"), ("episode", "profile"), ("episode", "safe"),
                 ("results", "estimator", "x"), ("results", "estimator", "n")):
        a, b = chunk, back
        for p in path:
            a, b = a[p], b[p]
        assert a.dtype == b.dtype and a.shape == b.shape, path
        assert a.tobytes() == b.tobytes(), path  # bit for bit, NaN and inf included
    # a plain Parquet file: other tools read it without hmhs
    import pyarrow.parquet as pq

    table = pq.read_table(store.path(3))
    assert "results/estimator/x" in table.column_names and table.num_rows == 7


def test_chunk_arrays_must_share_their_length(tmp_path):
    with st.open_store(tmp_path, {}, kind="test") as store, pytest.raises(ValueError, match="first dim"):
        store.write(0, {"a": np.zeros(3), "b": np.zeros(4)})


def test_records_compare_field_by_field():
    a = st.spec_record(SPEC)
    b = st.spec_record(CampaignSpec(params=PAPER, episodes=100, chunk_size=20, seed=SEED, duration=8.0))
    assert st.spec_hash(a) == st.spec_hash(b) and st.first_difference(a, b) is None
    from hmhs.examples.intersection import IntersectionParams

    c = st.spec_record(CampaignSpec(episodes=100, chunk_size=20, seed=SEED, duration=8.0,
                                    params=IntersectionParams(d_bar=0.35)))
    assert st.first_difference(a, c) == ("params.d_bar", 0.4, 0.35)
    assert st.first_difference({"x": [1, 2]}, {"x": [1, 2, 3]})[0] == "x"


# --- refusals ----------------------------------------------------------------------------------


def test_a_folder_of_another_specification_is_refused_naming_the_field(tmp_path):
    with campaign_store(SPEC, tmp_path):
        pass
    other = CampaignSpec(params=PAPER, episodes=100, chunk_size=20, seed=SEED + 1, duration=8.0)
    with pytest.raises(StoreError) as info:
        campaign_store(other, tmp_path, resume=True)
    msg = str(info.value)
    assert "\n" not in msg and f"seed is {SEED} there, {SEED + 1} here" in msg
    with pytest.raises(StoreError, match="chunks is 5 there, 6 here"):
        campaign_store(CampaignSpec(params=PAPER, episodes=120, chunk_size=20, seed=SEED, duration=8.0),
                       tmp_path, resume=True)
    with pytest.raises(StoreError, match="supervisors"):
        campaign_store(CampaignSpec(params=PAPER, episodes=100, chunk_size=20, seed=SEED, duration=8.0,
                                    supervisors="estimator"), tmp_path, resume=True)
    with pytest.raises(StoreError, match="already holds"):  # not silently overwritten
        campaign_store(SPEC, tmp_path)
    with pytest.raises(StoreError, match="kind is 'campaign' there, 'falsify' here"):
        st.open_store(tmp_path, SPEC, kind="falsify", chunks=SPEC.chunks, resume=True)


def test_a_store_in_use_by_another_process_is_refused(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from hmhs.campaign import store; "
         f"s = store.open_store({str(tmp_path)!r}, {{}}, kind='t'); "
         "print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(StoreError, match="another running process"):
            st.open_store(tmp_path, {}, kind="t", resume=True)
    finally:
        holder.kill()
        holder.wait()
    st.open_store(tmp_path, {}, kind="t", resume=True).close()  # the lock dies with its process


def test_unwritable_folders_are_one_line_errors(tmp_path):
    (tmp_path / "file").write_text("x")
    for bad in (tmp_path / "file", tmp_path / "file" / "sub"):
        with pytest.raises(StoreError) as info:
            campaign_store(SPEC, bad)
        assert "\n" not in str(info.value) and str(info.value).startswith("out:")


def _mount_tmpfs(where: Path, options: str) -> bool:
    if os.geteuid() != 0:
        return False
    where.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                          capture_output=True)
    return done.returncode == 0


def test_read_only_file_system_is_a_one_line_error(tmp_path):
    ro = tmp_path / "ro"
    if not _mount_tmpfs(ro, "ro,size=64k"):
        pytest.skip("mounting a tmpfs needs root")
    try:
        with pytest.raises(StoreError, match="Read-only file system"):
            campaign_store(SPEC, ro / "run")
    finally:
        subprocess.run(["umount", str(ro)], check=True)


# --- full disk ---------------------------------------------------------------------------------


def _check_consistent(folder: Path, spec: CampaignSpec, reference) -> None:
    """Only complete chunks and no temp files; resuming on a disk with room gives the reference."""
    names = sorted(os.listdir(folder))
    assert not [n for n in names if n.endswith(".tmp")], names
    with campaign_store(spec, folder, resume=True) as store:
        for i in store.completed():
            store.read(i)  # every stored chunk reads back
        res = run_campaign(spec, store=store)
    assert comparable(res.metrics) == comparable(reference.metrics)


def test_injected_enospc_is_one_line_and_leaves_a_resumable_store(tmp_path, monkeypatch, reference):
    real = st._write_bytes
    calls = {"n": 0}

    def fill_up(fd, data):
        calls["n"] += 1
        if calls["n"] == 7:  # write check, manifest, chunks 0 and 1 (+ hashes) fit; chunk 2 fills it
            os.write(fd, bytes(data)[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd, data)

    folder = tmp_path / "run"
    monkeypatch.setattr(st, "_write_bytes", fill_up)
    with campaign_store(SPEC, folder) as store, pytest.raises(StoreError) as info:
        run_campaign(SPEC, store=store)
    msg = str(info.value)
    assert "\n" not in msg and "No space left on device" in msg and "chunk-000002" in msg
    monkeypatch.setattr(st, "_write_bytes", real)
    assert sorted(os.listdir(folder)) == [".lock", "chunk-000000.parquet", "chunk-000000.parquet.sha256",
                                          "chunk-000001.parquet", "chunk-000001.parquet.sha256",
                                          "manifest.json"]
    _check_consistent(folder, SPEC, reference)


def test_real_full_disk_on_a_small_tmpfs(tmp_path, reference):
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "size=64k"):
        pytest.skip("mounting a tmpfs needs root")
    try:
        with campaign_store(SPEC, disk / "run") as store, pytest.raises(StoreError) as info:
            run_campaign(SPEC, store=store)
        assert "No space left on device" in str(info.value) and "\n" not in str(info.value)
        stored = len([n for n in os.listdir(disk / "run") if n.endswith(".parquet")])
        assert 0 < stored < SPEC.chunks  # the disk filled up mid-campaign
        saved = tmp_path / "copy"  # "free space": move the folder to a disk with room
        subprocess.run(["cp", "-a", str(disk / "run"), str(saved)], check=True)
    finally:
        subprocess.run(["umount", str(disk)], check=True)
    _check_consistent(saved, SPEC, reference)


# --- resume --------------------------------------------------------------------------------------


def test_interrupted_in_process_then_resumed_gives_identical_metrics(tmp_path, monkeypatch, reference):
    from hmhs.campaign import runner

    real = runner.run_chunk
    for stop_after in (0, 2, 4):
        folder = tmp_path / f"stop{stop_after}"
        calls = {"n": 0}

        def interrupting(spec, index, stop_after=stop_after, calls=calls):
            if calls["n"] == stop_after:
                raise KeyboardInterrupt
            calls["n"] += 1
            return real(spec, index)

        monkeypatch.setattr(runner, "run_chunk", interrupting)
        with campaign_store(SPEC, folder) as store, pytest.raises(CampaignInterrupted) as info:
            run_campaign(SPEC, store=store)
        assert (info.value.done, info.value.total) == (stop_after, SPEC.chunks)
        monkeypatch.setattr(runner, "run_chunk", real)
        with campaign_store(SPEC, folder, resume=True) as store:
            assert len(store.completed()) == stop_after
            res = run_campaign(SPEC, store=store)
        assert res.metrics["campaign"]["store"]["resumed_chunks"] == stop_after
        assert comparable(res.metrics) == comparable(reference.metrics), stop_after
        for name in SPEC.supervisors:
            for k, v in reference.results[name].items():
                assert v.tobytes() == res.results[name][k].tobytes(), (name, k)


def _child(folder: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(CHILD), str(folder), str(SPEC.episodes), str(SPEC.chunk_size), str(SEED),
         str(SPEC.duration), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_for_chunks(folder: Path, n: int, proc: subprocess.Popen, timeout: float = 120.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        have = len(list(folder.glob("chunk-*.parquet"))) if folder.exists() else 0
        if have >= n or proc.poll() is not None:
            return have
        time.sleep(0.02)
    raise AssertionError(f"no {n} chunks after {timeout} s")


def test_sigint_by_pid_at_several_points_then_resume_is_bit_identical(tmp_path, reference):
    """A real SIGINT to a campaign process (by pid) after 0, 1 and 3 stored chunks; resume each."""
    folder = tmp_path / "run"
    for k, at in enumerate((0, 1, 3)):
        proc = _child(folder, *(["--resume"] if k else []))
        assert proc.stdout.readline().strip() == "running", proc.stderr.read()
        have = _wait_for_chunks(folder, at, proc)
        if at == 0:
            time.sleep(0.3)  # inside the first chunk
        assert proc.poll() is None, "finished before the interrupt"
        t = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        latency = time.monotonic() - t
        print(f"SIGINT after {have} stored chunks: exited in {latency:.2f} s")
        assert proc.returncode == 130, err
        assert out.strip().startswith("interrupted:") and "of 5 chunks stored" in out, out
        assert len(list(folder.glob("chunk-*.parquet"))) >= at
        assert not list(folder.glob(".*.tmp"))
    with campaign_store(SPEC, folder, resume=True) as store:
        res = run_campaign(SPEC, store=store)
    assert 0 < res.metrics["campaign"]["store"]["resumed_chunks"] < SPEC.chunks
    assert comparable(res.metrics) == comparable(reference.metrics)


def test_execute_is_generic_over_specs_and_chunk_functions(tmp_path):
    spec = {"n": 3, "scale": 2.0}
    out = execute(_squares, spec, 4, store=st.open_store(tmp_path, spec, kind="demo", chunks=4))
    assert [c["index"] for c in out] == [0, 1, 2, 3]
    assert out[2]["y"].tolist() == [0.0, 2.0, 8.0] and out[2]["y"].dtype == np.float64


def _squares(spec: dict, i: int) -> dict:
    x = np.arange(spec["n"], dtype=float) + 0 * i
    return {"index": i, "y": spec["scale"] * x**2 if i == 2 else x}


def test_falsification_interrupted_then_resumed_replays_to_the_same_result(tmp_path, monkeypatch):
    from hmhs.campaign import falsify as fz

    spec = fz.FalsificationSpec(params=PAPER, supervisor="estimator", corners=32, sobol=32, de_popsize=2,
                                de_maxiter=2, horizon=10.0, seed=SEED)
    ref = fz.falsify(spec).to_dict()
    real = fz.evaluate
    calls = {"n": 0}

    def interrupting(s, theta):
        if calls["n"] == 3:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(s, theta)

    monkeypatch.setattr(fz, "evaluate", interrupting)
    with st.open_store(tmp_path, spec, kind="falsify") as store, pytest.raises(KeyboardInterrupt):
        fz.falsify(spec, store=store)
    monkeypatch.setattr(fz, "evaluate", real)
    with st.open_store(tmp_path, spec, kind="falsify", resume=True) as store:
        assert store.completed() == [0, 1, 2]
        res = fz.falsify(spec, store=store).to_dict()
    for r in (ref, res):
        r.pop("seconds"), r.pop("first_collision_seconds")
        for s in r["stages"]:
            s.pop("seconds")
    assert json.dumps(res, sort_keys=True) == json.dumps(ref, sort_keys=True)
    # a stored batch computed for other candidates is refused, not silently reused
    other = fz.FalsificationSpec(params=PAPER, supervisor="estimator", corners=32, sobol=32, de_popsize=2,
                                 de_maxiter=2, horizon=10.0, seed=SEED + 1)
    with st.open_store(tmp_path, spec, kind="falsify", resume=True) as store:
        with pytest.raises(StoreError, match="other candidates"):
            fz.falsify(other, store=store)
