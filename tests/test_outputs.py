"""Outputs say what they mean: console lines a newcomer reads after each command."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from hmhs.cli import app
from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model


def _run(*args: str) -> str:
    res = CliRunner().invoke(app, list(args), terminal_width=200)
    assert res.exit_code == 0, res.output
    return res.output


def test_initially_infeasible_noisy_run_is_said_on_the_console(tmp_path):
    """summary.json records it, and so does the console: the safety claim excludes such runs."""
    out = _run("run", "intersection", "--out", str(tmp_path / "r"), "--no-figures",
               "--position-error", "2", "--speed-error", "0.3", "--error-policy", "bias")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["measurement"]["initially_infeasible"] is True
    flat = " ".join(out.split())
    assert "initially infeasible" in flat and "guarantee does not cover this run" in flat


def test_feasible_run_has_no_infeasibility_warning_and_explains_min_separation(tmp_path):
    out = _run("run", "intersection", "--out", str(tmp_path / "r"), "--no-figures",
               "--position-error", "0.25", "--speed-error", "0.05")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["measurement"]["initially_infeasible"] is False
    flat = " ".join(out.split())
    assert "initially infeasible" not in flat
    assert "min sep: the smallest distance of (p1, p2) to the conflict box" in flat


def test_sumo_run_explains_the_monitors_flags(tmp_path):
    """The default SUMO episode flags two yielders that set off again: the console says what a
    flag is, per foe, instead of leaving 'envelope (flagged)' to be read as a fault."""
    from tests.conftest import require_extra

    require_extra("libsumo", "sumo")
    out = _run("sumo", "run", "--out", str(tmp_path / "s"), "--no-figures")
    runs = json.loads((tmp_path / "s" / "summary.json").read_text())["runs"]
    flagged = [f for f, v in runs["hmhs"]["foes_flagged"].items() if v]
    assert flagged, "the shipped episode has yielders that set off again"
    flat = " ".join(out.split())
    for f in flagged:
        assert f in flat
    assert "A flag is the monitor working, not a fault" in flat
    assert all(len(line) <= 100 for line in out.splitlines() if "flag" in line)


def test_no_pyarrow_libsumo_warning_in_a_fresh_process(tmp_path):
    """libsumo prints a pyarrow/libarrow version warning at import unless the versions match;
    the sumo extra pins the matching pyarrow, so a SUMO command prints no such line."""
    import subprocess
    import sys

    from tests.conftest import require_extra

    require_extra("libsumo", "sumo")
    res = subprocess.run([sys.executable, "-m", "hmhs", "sumo", "run", "--out", str(tmp_path / "s"),
                          "--duration", "2", "--no-figures"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "incompatible with libsumo" not in res.stdout + res.stderr


def test_scene_file_runs_write_provenance(tmp_path):
    """docs/campaigns.md promises provenance.json in every result folder: scene runs too."""
    from importlib import resources

    path = str(resources.files("hmhs.examples") / "four-way.toml")
    for args, d in ((("run", "four-way"), "fw"), (("run", "--config", path), "cfg")):
        _run(*args, "--out", str(tmp_path / d), "--no-figures")
        rec = json.loads((tmp_path / d / "provenance.json").read_text())
        assert rec["status"] == "completed" and rec["seeds"] == {"disturbance": 0}
        assert rec["command"].startswith("run")


def test_help_names_the_extras_to_install():
    """Rich markup ate '[gym]' ('needs hmhs'): every group's help names its pip extra whole."""
    flat = " ".join(_run("--help").split())
    assert "'hmhs[gym]'" in flat and "'hmhs[sumo]'" in flat
    assert "'hmhs[gym]'" in " ".join(_run("shield", "--help").split())


def test_hmhs_warnings_reach_the_user_as_one_note_line(capsys):
    """A GridEdgeWarning (shown by the shipped ``hmhs figure example3``) is one ``note:`` line
    without source paths; another package's warning keeps Python's own format."""
    import warnings

    from hmhs.cli import show_warning_as_note
    from hmhs.pre.grid.operator import GridEdgeWarning

    show_warning_as_note(GridEdgeWarning("Pre({q1}, target) touches the grid edge"), GridEdgeWarning,
                         "/somewhere/example3.py", 260)
    err = capsys.readouterr().err
    assert err == "note: Pre({q1}, target) touches the grid edge\n"
    with warnings.catch_warnings(record=True):  # Python's own display, not a note
        show_warning_as_note(DeprecationWarning("old"), DeprecationWarning, "/x/y.py", 3)
    assert "note:" not in capsys.readouterr().err
    assert warnings.showwarning is not show_warning_as_note  # only the CLI's main installs it


def test_mistyped_supervisor_gets_a_did_you_mean(tmp_path):
    res = CliRunner().invoke(app, ["evaluate", "intersection", "--supervisor", "estimatr",
                                   "--episodes", "10", "--out", str(tmp_path / "e")])
    assert res.exit_code != 0
    assert "did you mean 'estimator'?" in str(res.exception) + res.output
    assert not (tmp_path / "e").exists()


def test_errors_name_the_flag_the_user_typed(tmp_path):
    """A library field (chunk_size, window) is named as the command's flag, and a flag the user
    did not give is marked as the default (``--dt 0.15`` fails on the default window)."""
    import subprocess
    import sys

    def err(*args: str) -> str:
        res = subprocess.run([sys.executable, "-m", "hmhs", *args], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
        return res.stderr.strip()

    assert err("run", "intersection", "--dt", "0.15", "--out", str(tmp_path / "a")).startswith(
        "error: --window (default): must be a positive multiple of dt = 0.15")
    assert err("evaluate", "intersection", "--chunk-size", "0", "--out", str(tmp_path / "b")).startswith(
        "error: --chunk-size: must be a positive integer")
    assert not any(tmp_path.iterdir())


def test_share_intervals_print_as_intervals(tmp_path):
    """0 overrides in n episodes: the Wilson interval is [0, x] (it printed 0.000 (1.73e-18-0.0188))."""
    _run("evaluate", "intersection", "--episodes", "40", "--supervisor", "none,estimator",
         "--out", str(tmp_path / "e"), "--no-progress")
    table = (tmp_path / "e" / "table.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| none "))
    assert "0.000 [0, 0." in row and "e-1" not in row


def test_report_names_fields_with_units_and_knows_shield_sumo_and_figure_folders(tmp_path):
    """A run report labels its fields in words with units; a shield or SUMO folder is labelled
    as what it is, without the intersection campaign's table footnotes; a figure folder (PNGs
    and provenance only) gets a page instead of a refusal."""
    from tests.conftest import require_extra

    _run("run", "intersection", "--out", str(tmp_path / "r"), "--no-figures", "--duration", "10")
    _run("report", str(tmp_path / "r"))
    page = (tmp_path / "r" / "report.html").read_text()
    assert "minimum separation to the conflict (m;" in page and "sampling period dt (s)" in page
    assert "<td>min_separation</td>" not in page

    require_extra("highway_env", "gym")
    _run("shield", "evaluate", "--episodes", "1", "--chunk-size", "1", "--out", str(tmp_path / "g"),
         "--no-render", "--no-progress")
    _run("report", str(tmp_path / "g"))
    page = (tmp_path / "g" / "report.html").read_text()
    assert "shield campaign (hmhs shield evaluate)" in page
    assert "campaign (hmhs evaluate)" not in page and "Clopper" not in page

    fig = tmp_path / "f"
    fig.mkdir()
    (fig / "provenance.json").write_text(json.dumps({"command": "figure", "status": "completed"}))
    _run("report", str(fig))
    assert "paper figure (hmhs figure)" in (fig / "report.html").read_text()


def test_interrupt_after_the_last_chunk_still_says_of_n(tmp_path, capsys):
    """Ctrl-C during the final writes (after the chunks) reported 'interrupted: 2 chunks stored'
    without the total; it is 'N of M' as for an interrupt during the chunks."""
    import pytest

    from hmhs.app.runs import open_chunks, recorded
    from hmhs.campaign import CampaignSpec

    spec = CampaignSpec(params=PAPER, episodes=4, chunk_size=2)

    @recorded("evaluate")
    def body() -> None:
        store = open_chunks(tmp_path / "o", spec, kind="campaign", chunks=spec.chunks, resume=False)
        with store:
            raise KeyboardInterrupt

    (tmp_path / "o").mkdir()
    with pytest.raises(SystemExit) as exc:
        body()
    assert exc.value.code == 130
    assert "interrupted: 0 of 2 chunks stored in" in capsys.readouterr().err
