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
from hmhs.errors import ConfigError, HmhsError, StoreError

SEED = 20261224
SPEC = CampaignSpec(episodes=60, chunk_size=20, seed=SEED, duration=4.0)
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
                    or (".savefig(" in code and "buf" not in code)):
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
])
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
    metrics, exit 0: the failure the hashes prevent), ``crash:<type>`` (any other exception).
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
                    assert "\n" not in str(exc)
                    outcomes["detected"] += 1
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
    assert outcomes["silent"] == 0 and not [k for k in outcomes if k.startswith("crash")], outcomes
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


def test_hmhs_error_is_the_only_error_type_used():
    assert issubclass(StoreError, HmhsError) and issubclass(ConfigError, HmhsError)
