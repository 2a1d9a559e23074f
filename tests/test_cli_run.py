"""`hmhs run intersection`: files written, numbers consistent with the library, bad input -> exit 2."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from hmhs.cli import app, main
from hmhs.examples import intersection as I
from hmhs.simulate import simulate

PNG = b"\x89PNG\r\n\x1a\n"


def test_run_intersection_writes_summary_and_figures(tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "intersection", "--out", str(out), "--duration", "25"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    for key in ("collision", "overrides", "steps", "estimate_switch_times", "min_separation",
                "params", "seed", "without_supervisor", "without_estimator", "scenario"):
        assert key in summary
    assert summary["steps"] == 250 and summary["seed"] == 0
    assert summary["params"] == I.IntersectionParams().to_dict()
    # the numbers are those of the library run of the same scenario
    ref = simulate(I.closed_loop(), I.default_scenario(25.0, 0))
    assert summary["overrides"] == int(ref.overrides[0])
    assert summary["collision"] is False and summary["without_supervisor"]["collision"] is True
    assert summary["min_separation"] == pytest.approx(float(ref.min_separation[0]))
    t = summary["estimate_switch_times"]
    assert 0 == t["{a,b,c}"] < t["{b,c}"] < t["{b}"]
    assert sorted(summary["figures"]) == sorted(
        ["snapshots.png", "topdown.png", "timeline.png", "timeline_no_supervisor.png",
         "timeline_no_estimator.png"]
    )
    for name in summary["figures"]:
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 20_000
    assert "supervisor + estimator" in res.output


def test_run_intersection_overrides_and_seed(tmp_path):
    out = tmp_path / "r2"
    res = CliRunner().invoke(
        app,
        ["run", "intersection", "--out", str(out), "--duration", "8", "--seed", "3", "--dt", "0.05",
         "--window", "0.5", "--k2", "0", "--vmax", "28", "--no-figures"],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["steps"] == 160
    assert summary["params"]["dt"] == 0.05 and summary["params"]["window"] == 0.5
    assert summary["params"]["k2"] == 0.0 and summary["params"]["vmax"] == 28.0
    assert summary["figures"] == [] and not list(out.glob("*.png"))
    p = I.IntersectionParams(dt=0.05, window=0.5, k2=0.0, vmax=28.0)
    ref = simulate(I.closed_loop(p), I.default_scenario(8.0, 3))
    assert summary["final_state"] == pytest.approx(ref.final_state[0].tolist())
    other = simulate(I.closed_loop(p), I.default_scenario(8.0, 4))
    assert not np.allclose(ref.final_state, other.final_state)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--dt", "-1"], "dt"),
        (["--dt", "0"], "dt"),
        (["--window", "0.15"], "window"),
        (["--vmax", "1"], "vmax"),
        (["--vmin", "0"], "vmin"),
        (["--k2", "-0.5"], "k2"),
        (["--k2", "nan"], "k2"),
        (["--d-bar", "0.7"], "beta_a"),
        (["--seed", "-1"], "--seed"),
        (["--duration", "0"], "--duration"),
        (["--duration", "inf"], "--duration"),
        (["--duration", "abc"], "duration"),
    ],
)
def test_bad_values_exit_2_with_one_line(tmp_path, monkeypatch, capsys, args, field):
    monkeypatch.setattr(sys, "argv", ["hmhs", "run", "intersection", "--out", str(tmp_path), *args])
    with pytest.raises(SystemExit) as info:
        main()
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error:") and field in err
    assert not (tmp_path / "summary.json").exists()


def test_unwritable_out_exits_2(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setattr(
        sys, "argv", ["hmhs", "run", "intersection", "--out", str(blocker / "sub"), "--duration", "1",
                      "--no-figures"]
    )
    with pytest.raises(SystemExit) as info:
        main()
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err
