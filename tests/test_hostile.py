"""Hostile folders, flipped bits and absurd sizes: one line and exit 2, or a correct result.

Each numbered part reproduces one item of the hostile-input review: writes through symbolic
links and data that starts a new line (1), report inputs that are links, FIFOs, devices, huge or
malformed (2), flipped bits in stored chunks (3), sizes that exhaust memory (4), the network
address of --listen (5), stale and lost results (6), errors after the work (7). The fuzz tests
at the end keep these properties on generated inputs with a bounded number of examples.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmhs.app import report
from hmhs.campaign import CampaignSpec, run_campaign
from hmhs.campaign.runner import campaign_store
from hmhs.errors import ConfigError, StoreError
from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

SEED = 20261224
SPEC = CampaignSpec(params=PAPER, episodes=60, chunk_size=20, seed=SEED, duration=4.0)
PNG = b"\x89PNG\r\n\x1a\n" + b"\0" * 64  # signature + filler: enough for the embedding check


def _cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmhs", *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


def _one_line_exit_2(proc: subprocess.CompletedProcess) -> str:
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], err[-2000:])
    assert "\n" not in err and "Traceback" not in err and err.startswith("error: "), err
    return err


def _metrics_folder(root: Path, text: str = "x") -> Path:
    folder = root / "res"
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps({"supervisors": {"a": {"note": text}},
                                                     "campaign": {"label": text}}))
    return folder


# --- 1. report never writes through a link; data never starts a line -----------------------------


def test_report_refuses_a_symlinked_page_and_leaves_its_target_alone(tmp_path):
    folder = _metrics_folder(tmp_path, "\nimport pathlib; pathlib.Path('pwned').touch()\n")
    victim = tmp_path / "site.pth"
    victim.write_text("original\n")
    (folder / "report.html").symlink_to(victim)
    err = _one_line_exit_2(_cli("report", str(folder)))
    assert "symbolic link" in err and "--out" in err
    assert victim.read_text() == "original\n"
    assert (folder / "report.html").is_symlink()


def test_report_does_not_create_the_target_of_a_dangling_link(tmp_path):
    folder = _metrics_folder(tmp_path)
    (folder / "report.html").symlink_to(tmp_path / "created-elsewhere.html")
    _one_line_exit_2(_cli("report", str(folder)))
    assert not (tmp_path / "created-elsewhere.html").exists()
    err = _one_line_exit_2(_cli("report", str(folder), "--out", str(folder / "report.html")))
    assert "symbolic link" in err


def test_report_refuses_a_fifo_as_page(tmp_path):
    folder = _metrics_folder(tmp_path)
    os.mkfifo(folder / "page.html")
    err = _one_line_exit_2(_cli("report", str(folder), "--out", str(folder / "page.html"), timeout=30))
    assert "FIFO" in err


def test_no_value_of_a_result_file_starts_a_line_of_the_page(tmp_path):
    payload = "a\nimport os\rb\u2028c\x85d\x0be<script>"
    folder = _metrics_folder(tmp_path, payload)
    (folder / "provenance.json").write_text(json.dumps({"argv": [payload], "x": payload}))
    page = report.render(folder)
    assert "<script>" not in page
    for line in page.splitlines():  # str.splitlines: every separator a reader may honour
        assert not line.startswith("import os"), line
        assert "\u2028" not in line and "\x85" not in line
    assert "import os" in page  # the value is shown, escaped


def test_restrictiveness_lines_from_the_file_do_not_start_a_line(tmp_path):
    evil = "x\nimport os\n"
    folder = tmp_path / "res"
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps({
        "restrictiveness_order": [evil, "b"],
        "restrictiveness": [{"status": "holds", "higher": evil, "episodes": 3, "confidence": 0.95}],
        "ordering_checks": {evil: {"status": evil, "mean_difference": 0.1, "ci": [0, 1],
                                   "episodes": 3}}}))
    page = report.render(folder)
    assert "import os" in page
    assert not [line for line in page.splitlines() if line.lstrip().startswith("import os")]


def test_markdown_table_cells_stay_in_their_row():
    from hmhs.app.campaign_report import markdown_table

    text = markdown_table([["name", "x"], ["a\n| injected | row |\n<b>", "1"]])
    lines = text.split("\n")
    assert len(lines) == 3 and "<b>" not in text


def test_every_written_file_goes_through_the_atomic_writer():
    """Grep of the product: no plain write_text / open(..., 'w') / savefig to a path left."""
    src = Path(__file__).resolve().parents[1] / "src" / "hmhs"
    bad = []
    for py in src.rglob("*.py"):
        if "integrations/sumo/data" in str(py):
            continue
        for n, line in enumerate(py.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#")[0]
            if ">>>" in code:
                continue
            if (".write_text(" in code or ".write_bytes(" in code or "json.dump(" in code
                    or ("open(" in code and ("'w" in code or '"w' in code))
                    or ((".savefig(" in code or "np.save" in code) and "(buf" not in code)
                    or ("to_parquet(" in code)):
                bad.append(f"{py.relative_to(src)}:{n}: {line.strip()}")
    assert not bad, bad


def test_atomic_writer_replaces_the_link_not_its_target_and_survives_enospc(tmp_path, monkeypatch):
    from hmhs import safeio

    target = tmp_path / "metrics.json"
    target.write_text("old")
    monkeypatch.setattr(safeio, "write_all", lambda fd, data: (_ for _ in ()).throw(
        OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))))
    with pytest.raises(StoreError) as info:
        safeio.atomic_write(target, b"new")
    assert "No space left on device" in str(info.value) and "\n" not in str(info.value)
    assert target.read_text() == "old" and sorted(os.listdir(tmp_path)) == ["metrics.json"]
    # a temp name planted as a link is never followed: the writer only creates new files
    monkeypatch.undo()
    (tmp_path / "x").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(StoreError, match="symbolic link"):
        safeio.atomic_write(tmp_path / "x", b"y")
    assert not (tmp_path / "elsewhere").exists()


# --- 2. report inputs: regular files in the folder, of the right type and size --------------------


def _hostile_folder(root: Path) -> Path:
    folder = _metrics_folder(root, "fine")
    secret = root / "secret.txt"
    secret.write_text("SECRET-OUTSIDE-THE-FOLDER")
    (folder / "passwd.png").symlink_to("/etc/passwd")
    (folder / "secret.png").symlink_to(secret)
    (folder / "env.png").symlink_to("/proc/self/environ")
    (folder / "null.png").symlink_to("/dev/null")
    os.mkfifo(folder / "fifo.png")
    (folder / "text.png").write_text("SECRET-NOT-A-PNG")
    with open(folder / "huge.png", "wb") as fh:  # sparse: a size over the cap, no disk used
        fh.write(PNG)
        fh.truncate(report.MAX_PNG_BYTES + 1)
    (folder / "ok.png").write_bytes(PNG)
    return folder


def test_report_embeds_only_regular_png_files_inside_the_folder(tmp_path):
    folder = _hostile_folder(tmp_path)
    proc = _cli("report", str(folder), timeout=60)  # a FIFO must not hang it
    assert proc.returncode == 0, proc.stderr
    page = (folder / "report.html").read_text()
    assert page.count("<figure>") == 1 and "ok.png</figcaption>" in page
    import base64

    for leak in (b"SECRET", b"root:", os.environ.get("PATH", "PATH=").encode()):
        assert base64.b64encode(leak)[:8].decode() not in page and leak.decode() not in page
    for name in ("passwd.png", "env.png", "fifo.png", "text.png", "huge.png", "null.png"):
        assert name in page  # listed as left out, with the reason


@pytest.mark.parametrize("content, words", [
    ("[" * 100_000 + "]" * 100_000, "not usable JSON"),
    ("[1, 2]", "must hold a JSON object"),
    ('{"a": ' * 40 + "1" + "}" * 40, "nested deeper"),
    ("1" * 5000, "not usable JSON"),
    ("\xff\xfe", "not UTF-8"),
], ids=["deep", "list", "nested", "long-int", "not-utf8"])  # short ids: pytest puts the id in
# PYTEST_CURRENT_TEST, and a 200 kB one makes every subprocess fail with E2BIG (seen under CI=true)
def test_malformed_result_files_are_one_line(tmp_path, content, words):
    folder = tmp_path / "res"
    folder.mkdir()
    (folder / "metrics.json").write_bytes(content.encode("latin-1") if content == "\xff\xfe"
                                          else content.encode())
    assert words in _one_line_exit_2(_cli("report", str(folder)))


@pytest.mark.parametrize("value", [[1, 2], "text", 3, None, {"a": [1, {"b": "c"}]}])
def test_fields_of_the_wrong_type_give_a_page_not_a_traceback(tmp_path, value):
    folder = tmp_path / "res"
    folder.mkdir()
    data = {"campaign": value, "supervisors": value, "ordering_checks": value,
            "restrictiveness_order": value, "restrictiveness": value}
    (folder / "metrics.json").write_text(json.dumps(data))
    (folder / "summary.json").write_text(json.dumps({"params": value, "collision": value,
                                                     "overrides": value, "min_separation": value,
                                                     "without_supervisor": value}))
    (folder / "falsification.json").write_text(json.dumps({"results": value, "seed": value}))
    (folder / "provenance.json").write_text(json.dumps({"x": value}))
    assert report.render(folder).startswith("<!DOCTYPE html>")


def test_result_files_that_are_links_or_fifos_are_refused(tmp_path):
    folder = tmp_path / "res"
    folder.mkdir()
    (folder / "metrics.json").symlink_to("/etc/passwd")
    assert "symbolic link" in _one_line_exit_2(_cli("report", str(folder)))
    (folder / "metrics.json").unlink()
    os.mkfifo(folder / "metrics.json")
    assert "FIFO" in _one_line_exit_2(_cli("report", str(folder), timeout=30))


# --- 3. stored chunks carry a content hash --------------------------------------------------------


def _comparable(metrics: dict) -> str:
    m = json.loads(json.dumps(metrics))
    for key in ("seconds", "chunk_seconds", "cpu_seconds", "store"):
        m["campaign"].pop(key, None)
    return json.dumps(m, sort_keys=True)


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    folder = tmp_path_factory.mktemp("store") / "chunks"
    with campaign_store(SPEC, folder) as store:
        ref = run_campaign(SPEC, store=store)
        store.mark_complete()
    return folder, _comparable(ref.metrics)


def flip_sweep(folder: Path, reference: str, names: list[str], stride: int) -> Counter:
    """Flip one bit at every ``stride``-th byte of each named store file, then resume.

    Outcomes: ``detected`` (one-line StoreError), ``harmless`` (same metrics), ``silent`` (other
    metrics, exit 0: the failure the hashes prevent), ``multi-line error``, ``crash:<type>`` (any
    other exception).
    """
    outcomes: Counter = Counter()
    for name in names:
        path = folder / name
        original = path.read_bytes()
        try:
            for pos in range(0, len(original), stride):
                data = bytearray(original)
                data[pos] ^= 1 << (pos % 8)
                path.write_bytes(bytes(data))
                try:
                    with campaign_store(SPEC, folder, resume=True) as store:
                        res = run_campaign(SPEC, store=store)
                    outcomes["harmless" if _comparable(res.metrics) == reference else "silent"] += 1
                except StoreError as exc:
                    outcomes["detected" if "\n" not in str(exc) else "multi-line error"] += 1
                except Exception as exc:  # noqa: BLE001 - counted, then asserted absent
                    outcomes[f"crash:{type(exc).__name__}"] += 1
        finally:
            path.write_bytes(original)
    return outcomes


def test_a_flipped_bit_in_a_stored_chunk_is_refused_naming_the_chunk(stored):
    folder, reference = stored
    path = folder / "chunk-000001.parquet"
    original = path.read_bytes()
    data = bytearray(original)
    data[len(data) // 3] ^= 0x04
    path.write_bytes(bytes(data))
    try:
        with pytest.raises(StoreError) as info:
            campaign_store(SPEC, folder, resume=True)
        msg = str(info.value)
        assert "chunk 1" in msg and "SHA-256" in msg and "\n" not in msg
    finally:
        path.write_bytes(original)
    with campaign_store(SPEC, folder, resume=True) as store:
        assert _comparable(run_campaign(SPEC, store=store).metrics) == reference


def test_bit_flip_sweep_has_no_silent_change(stored):
    folder, reference = stored
    stride = int(os.environ.get("HMHS_FLIP_STRIDE", "211"))  # the full sweep: HMHS_FLIP_STRIDE=5
    names = ["chunk-000001.parquet", "chunk-000001.parquet.sha256", "manifest.json"]
    outcomes = flip_sweep(folder, reference, names, stride)
    print(f"bit-flip sweep (stride {stride}): {dict(outcomes)}")
    assert outcomes["silent"] == 0 and outcomes["multi-line error"] == 0, outcomes
    assert not [k for k in outcomes if k.startswith("crash")], outcomes
    assert outcomes["detected"] > 0


@pytest.mark.parametrize("manifest", ["[]", '{"format": 1}', "{", '{"format": "hmhs-chunks/2", '
                                      '"kind": "campaign", "spec": {}, "spec_sha256": "0"}'])
def test_malformed_manifest_is_one_line(tmp_path, manifest):
    folder = tmp_path / "chunks"
    folder.mkdir()
    (folder / "manifest.json").write_text(manifest)
    with pytest.raises(StoreError) as info:
        campaign_store(SPEC, folder, resume=True)
    assert "\n" not in str(info.value)


# --- fuzz: hostile report folders ----------------------------------------------------------------

_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda inner: st.lists(inner, max_size=4)
                     | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=20)
_keys = st.sampled_from(["campaign", "supervisors", "ordering_checks", "restrictiveness_order",
                         "restrictiveness", "params", "results", "seed", "collision", "overrides",
                         "min_separation", "without_supervisor", "x"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(sorted(report.KINDS)), body=st.dictionaries(_keys, _json, max_size=6),
       raw=st.binary(max_size=64), as_raw=st.booleans())
def test_fuzz_report_folder_gives_a_page_or_one_line(tmp_path_factory, name, body, raw, as_raw):
    folder = tmp_path_factory.mktemp("fuzz")
    (folder / name).write_bytes(raw if as_raw else json.dumps(body).encode())
    (folder / "f.png").write_bytes(raw)
    try:
        page = report.render(folder)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    assert page.startswith("<!DOCTYPE html>")
    assert "<script" not in page.lower()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=40))
def test_fuzz_values_never_start_a_line_or_a_tag(tmp_path_factory, text):
    from hmhs.app.campaign_report import markdown_table

    folder = _metrics_folder(tmp_path_factory.mktemp("esc"), "\n#" + text + "<i>")
    for line in report.render(folder).splitlines():
        assert not line.startswith("#") and "<i>" not in line
    assert len(markdown_table([["a"], [text + "\n<i>"]]).splitlines()) == 3



# --- 4. resource caps before any work ------------------------------------------------------------


def _invoke(*args: str):
    from typer.testing import CliRunner

    from hmhs.cli import app

    return CliRunner().invoke(app, list(args))


def _refused(result, *words: str) -> str:
    err = result.stderr.strip()
    assert result.exit_code == 2, (result.exit_code, result.output[-1500:])
    assert "\n" not in err and err.startswith("error: "), err
    for w in words:
        assert w in err, err
    return err


@pytest.mark.parametrize("args, words", [
    (["run", "intersection", "--actuation-delay", "1e9", "--no-figures"],
     ["--actuation-delay", "10000 steps"]),
    (["run", "intersection", "--duration", "1e12", "--no-figures"], ["--duration", "10000000 steps"]),
    (["run", "intersection", "--duration", "600000", "--no-figures"], ["--duration", "GiB"]),
    (["evaluate", "intersection", "--episodes", "1000000000000"], ["--episodes", "10000000"]),
    (["evaluate", "intersection", "--duration", "1e12"], ["--duration", "steps"]),
    (["evaluate", "intersection", "--chunk-size", "1000000"], ["--chunk-size", "100000"]),
    (["evaluate", "intersection", "--episodes", "10000000", "--chunk-size", "10"],
     ["--chunk-size", "chunks"]),
    (["evaluate", "intersection", "--measurement-delay", "900", "--position-error", "0.1",
      "--chunk-size", "100000"], ["--chunk-size", "GiB per chunk"]),
    (["falsify", "intersection", "--horizon", "1e9"], ["--horizon", "steps"]),
    (["falsify", "intersection", "--corners", "100000000000"], ["--corners", "10000000"]),
    (["falsify", "intersection", "--de-popsize", "100000", "--de-maxiter", "100000"], ["--de-maxiter"]),
])
def test_absurd_sizes_are_refused_before_any_work(tmp_path, args, words):
    out = tmp_path / "out"
    _refused(_invoke(*args, "--out", str(out)), *words)
    assert not out.exists()  # nothing created: refused before the output folder


def _scene_file(tmp_path: Path, name: str, edit) -> Path:
    from hmhs import config

    text = config.example_path("four-way").read_text(encoding="utf-8")
    path = tmp_path / name
    path.write_text(edit(text), encoding="utf-8")
    return path


def test_scene_file_sizes_are_capped_in_check_and_run(tmp_path):
    f = _scene_file(tmp_path, "tiny-dt.toml", lambda t: t.replace("dt = 0.1 ", "dt = 1e-7", 1)
                    .replace("window = 1.0 ", "window = 1e-6", 1))
    for cmd in (["check", str(f)], ["run", "--config", str(f), "--out", str(tmp_path / "o")],
                ["evaluate", "--config", str(f), "--out", str(tmp_path / "o")]):
        _refused(_invoke(*cmd), "run.duration", "10000000 steps")
    assert not (tmp_path / "o").exists()


def test_check_applies_the_campaign_caps_of_evaluate(tmp_path):
    from hmhs import config

    text = config.example_path("intersection").read_text(encoding="utf-8")
    assert "\nepisodes = 10000" in text
    f = tmp_path / "big.toml"
    f.write_text(text.replace("\nepisodes = 10000", "\nepisodes = 100000000000", 1), encoding="utf-8")
    _refused(_invoke("check", str(f)), "campaign.episodes")
    _refused(_invoke("evaluate", "--config", str(f), "--out", str(tmp_path / "o")), "campaign.episodes")


# --- 5. --listen ---------------------------------------------------------------------------------


@pytest.mark.parametrize("host", ["0", "0.0.0.0", "192.168.1.10", "example.org", "[::]"])
def test_non_loopback_listen_needs_allow_remote(tmp_path, host):
    _refused(_invoke("evaluate", "intersection", "--listen", host, "--out", str(tmp_path / "o")),
             "--listen", "--allow-remote")
    assert not (tmp_path / "o").exists()


def test_allow_remote_prints_a_warning_and_loopback_is_silent(capsys):
    from hmhs.app.evaluate import check_listen_host

    assert check_listen_host("0.0.0.0", allow_remote=True) is False
    assert "warning" in capsys.readouterr().err
    for host in ("127.0.0.1", "localhost", "[::1]"):
        assert check_listen_host(host) is True
    assert capsys.readouterr().err == ""


def test_ipv6_loopback_cluster_starts():
    pytest.importorskip("distributed")
    from hmhs.campaign.runner import local_cluster

    cluster = local_cluster(1, processes=False, listen="[::1]")
    try:
        assert cluster.dashboard_link
    finally:
        cluster.close()


# --- 6. stale and lost results -------------------------------------------------------------------

EVAL = ["evaluate", "intersection", "--episodes", "40", "--chunk-size", "20", "--duration", "2",
        "--no-progress", "--supervisor", "estimator,unaware"]


def _metrics(folder: Path) -> dict:
    m = json.loads((folder / "metrics.json").read_text())
    for key in ("seconds", "chunk_seconds", "cpu_seconds", "store"):
        m["campaign"].pop(key, None)
    return m


def test_a_finished_folder_is_never_replaced_by_another_spec_unasked(tmp_path):
    out = tmp_path / "ev"
    assert _invoke(*EVAL, "--seed", "1", "--out", str(out)).exit_code == 0
    first = _metrics(out)
    for other in (["--seed", "2"], ["--seed", "1", "--episodes", "20"]):  # another seed, a smaller run
        err = _refused(_invoke(*EVAL, *other, "--out", str(out)), "--overwrite", "finished")
        assert "seed" in err or "episodes" in err
        assert _metrics(out) == first and len(list((out / "chunks").glob("chunk-*.parquet"))) == 2
    # the same specification again: replaced whole, same results
    assert _invoke(*EVAL, "--seed", "1", "--out", str(out)).exit_code == 0
    assert _metrics(out) == first


def test_overwrite_removes_the_earlier_results_before_any_work(tmp_path):
    from hmhs.app.runs import open_chunks
    from hmhs.campaign.runner import CampaignSpec as Spec

    out = tmp_path / "ev"
    assert _invoke(*EVAL, "--seed", "1", "--out", str(out)).exit_code == 0
    (out / "report.html").write_text("old page")
    from hmhs.examples.intersection import IntersectionParams

    spec = Spec(episodes=40, chunk_size=20, seed=2, duration=2.0, params=IntersectionParams())
    with pytest.raises(StoreError):
        open_chunks(out, spec, kind="campaign", chunks=spec.chunks, resume=False)
    with open_chunks(out, spec, kind="campaign", chunks=spec.chunks, resume=False, overwrite=True) as store:
        # a run killed now leaves no result of the earlier seed beside the new chunks
        assert store.completed() == []
        left = sorted(p.name for p in out.iterdir() if p.name != ".lock")
        assert left == ["chunks", "provenance.json"], left


def test_full_disk_at_the_final_writes_is_one_line_and_resumable(tmp_path, monkeypatch):
    from hmhs import safeio
    from hmhs.app.evaluate import evaluate

    ref = tmp_path / "ref"
    assert _invoke(*EVAL, "--seed", "3", "--out", str(ref)).exit_code == 0
    out = tmp_path / "ev"
    real = safeio.atomic_write

    def full(path, data, **kw):
        if Path(path).name == "metrics.json":
            raise StoreError(f"out: cannot write {str(path)!r} "
                             f"({os.strerror(errno.ENOSPC)})")  # what atomic_write raises on ENOSPC
        return real(path, data, **kw)

    def full_fd(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(safeio, "atomic_write", full)
    with pytest.raises(StoreError) as info:
        evaluate("intersection", out=str(out), progress=False, episodes=40, chunk_size=20, duration=2.0,
                 seed=3, supervisors="estimator,unaware")
    assert "No space left" in str(info.value) and "\n" not in str(info.value)
    monkeypatch.setattr(safeio, "atomic_write", real)
    assert not (out / "metrics.json").exists()
    # the same run without --resume is told to resume; --resume finishes it, same metrics
    _refused(_invoke(*EVAL, "--seed", "3", "--out", str(out)), "--resume")
    assert _invoke(*EVAL, "--seed", "3", "--out", str(out), "--resume").exit_code == 0
    assert _metrics(out) == _metrics(ref)
    # and a real ENOSPC from the descriptor write (the one place bytes reach the disk)
    monkeypatch.setattr(safeio, "write_all", full_fd)
    with pytest.raises(StoreError, match="No space left"):
        safeio.atomic_write(out / "metrics.json", b"{}")
    monkeypatch.undo()
    assert _metrics(out) == _metrics(ref)  # the old file is whole


# --- 7. errors after the work, or in the user's face ---------------------------------------------


def test_one_episode_is_refused_before_the_campaign(tmp_path):
    _refused(_invoke("evaluate", "intersection", "--episodes", "1", "--out", str(tmp_path / "o")),
             "--episodes", ">= 2")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("\nseed = 0", "\nseed = -1", 1), "run.seed"),
    (lambda t: t.replace("[4.0, 9.0]", "[9.0, 4.0]", 1), "run.switch_times[0][1]"),
])
def test_scene_file_errors_are_found_by_check_as_by_run(tmp_path, edit, field):
    f = _scene_file(tmp_path, "bad.toml", edit)
    _refused(_invoke("check", str(f)), field)
    _refused(_invoke("run", "--config", str(f), "--out", str(tmp_path / "o")), field)


def test_duration_not_a_multiple_of_dt_is_refused(tmp_path):
    _refused(_invoke("run", "intersection", "--duration", "0.15", "--out", str(tmp_path / "o")),
             "--duration", "multiple of dt = 0.1")
    _refused(_invoke("evaluate", "intersection", "--duration", "0.15", "--out", str(tmp_path / "o")),
             "--duration", "multiple")
    _refused(_invoke("falsify", "intersection", "--horizon", "20.05", "--out", str(tmp_path / "o")),
             "--horizon", "multiple")


def test_empty_string_options_are_refused(tmp_path):
    _refused(_invoke("run", "intersection", "--error-policy", "", "--position-error", "0.1",
                     "--out", str(tmp_path / "o")), "--error-policy")
    _refused(_invoke("init", ""), "path")


def test_delays_are_checked_against_the_models_dt(tmp_path):
    out = tmp_path / "o"
    r = _invoke("run", "intersection", "--measurement-delay", "0.05", "--dt", "0.05", "--duration", "1",
                "--no-figures", "--out", str(out))
    assert r.exit_code == 0, r.output
    _refused(_invoke("run", "intersection", "--measurement-delay", "0.05", "--duration", "1",
                     "--no-figures", "--out", str(out)), "--measurement-delay", "dt = 0.1")


def test_utf8_bom_and_fifo_scenario_files(tmp_path):
    from hmhs import config

    text = config.example_path("four-way").read_bytes()
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + text)
    r = _invoke("check", str(bom))
    assert r.exit_code == 0, r.output
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    proc = _cli("check", str(fifo), timeout=30)  # would block forever on open() before
    assert "FIFO" in _one_line_exit_2(proc)


# --- fuzz: oversized values ----------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(option=st.sampled_from(["--duration", "--actuation-delay", "--measurement-delay"]),
       exponent=st.integers(7, 300), mantissa=st.floats(1, 9.99))  # >= 1e7 s: over every cap
def test_fuzz_oversized_run_values_are_one_line(tmp_path_factory, option, exponent, mantissa):
    out = tmp_path_factory.mktemp("big") / "o"
    extra = ["--position-error", "0.1"] if "delay" in option else []
    r = _invoke("run", "intersection", option, f"{mantissa:.3f}e{exponent}", *extra, "--no-figures",
                "--out", str(out))
    _refused(r, option)
    assert not out.exists()
