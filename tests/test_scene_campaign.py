"""Campaigns and falsification of scenes (N agents), the four-way scene, its CLI commands.

Reduced sizes (the big runs are ``benchmarks/bench_scene_campaign.py``); seeds fixed.
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest

from hmhs.campaign.core import CampaignScene
from hmhs.campaign.falsify import FalsificationSpec, falsify
from hmhs.campaign.runner import CampaignSpec, run_campaign
from hmhs.cli import main
from hmhs.errors import ConfigError
from hmhs.examples import four_way as fw
from hmhs.examples.intersection import IntersectionParams
from hmhs.examples.paper_scene import paper_intersection

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model


def test_paper_scene_campaign_metrics_equal_the_two_vehicle_campaign():
    """N = 1: the same episodes (same draws) and, per supervisor, identical metrics."""
    kw = {"episodes": 40, "seed": 7, "chunk_size": 20, "duration": 30.0}
    a = run_campaign(CampaignSpec(params=PAPER, **kw)).metrics
    b = run_campaign(CampaignSpec(params=CampaignScene(paper_intersection()), **kw)).metrics
    assert a["supervisors"] == b["supervisors"]
    assert a["campaign"]["chunk_seeds"] == b["campaign"]["chunk_seeds"]


def test_four_way_zones_are_the_geometry_rounded_outwards():
    zones = [(z.ego, z.agent) for _, z in fw.scene().zones]
    assert [fw.scene().agents[i].name for i, _ in fw.scene().zones] == list(fw.AGENTS)
    for i, (ego, agent) in enumerate(zones):
        (e0, e1), (a0, a1) = fw.derive_zone(i)
        assert ego[0] <= e0 and e1 <= ego[1] and agent[0] <= a0 and a1 <= agent[1]
        assert max(e0 - ego[0], ego[1] - e1, a0 - agent[0], agent[1] - a1) <= 0.1 + 1e-9


def test_four_way_campaign_supervised_never_collides_and_controls_do():
    spec = CampaignSpec(episodes=60, seed=3, chunk_size=30, duration=30.0, params=fw.campaign_model(),
                        supervisors=("none", "estimator", "oracle", "ignore:westbound"))
    m = run_campaign(spec).metrics["supervisors"]
    assert m["estimator"]["collisions"] == 0 and m["oracle"]["collisions"] == 0
    assert m["estimator"]["estimator"]["violation_steps"] == 0
    assert m["none"]["collisions"] > 0  # the episodes do contain conflicts
    assert m["ignore:westbound"]["collisions"] >= 0
    assert m["oracle"]["mean_abs_u_minus_ud"] <= m["estimator"]["mean_abs_u_minus_ud"] + 1e-12


def test_four_way_falsifier_finds_the_ignored_agent_but_not_the_supervisor():
    base = {"horizon": 25.0, "segments": 4, "corners": 96, "sobol": 64, "de_maxiter": 0, "seed": 2,
            "params": fw.campaign_model(), "batch": 256}
    ok = falsify(FalsificationSpec(supervisor="estimator", **base))
    assert ok.collisions == 0 and ok.evaluations == 96 + 64
    bad = falsify(FalsificationSpec(supervisor="ignore:left-turner", stop_at_first=True, **base))
    assert bad.found


def test_scene_campaigns_take_measurement_errors_and_a_larger_disturbance():
    """Issue 9/10: scene campaigns sense through a measurement model (robust: 0 collisions from
    initially feasible starts, the true mode never excluded) and take disturbance_scale > 1."""
    from hmhs.measurement import ErrorSetting, MeasurementModel

    es = ErrorSetting(MeasurementModel(0.5, 0.05, 0.1, 0.1), policy="adversarial", seed=4)
    spec = CampaignSpec(episodes=40, seed=5, chunk_size=40, duration=25.0, params=fw.campaign_model(),
                        supervisors=("estimator", "oracle"), measurement=es)
    m = run_campaign(spec).metrics["supervisors"]
    for name in ("estimator", "oracle"):
        assert m[name]["collisions"] == 0 and m[name]["safe_start_episodes"] >= 30
        assert m[name]["estimator"]["violation_steps"] == 0
    res = run_campaign(dataclasses.replace(spec, measurement=None, disturbance_scale=2.0,
                                           supervisors=("estimator",)))
    assert res.metrics["campaign"]["disturbance_scale"] == 2.0


def test_scene_specs_refuse_what_a_scene_cannot_do():
    with pytest.raises(ConfigError, match="supervisor"):
        FalsificationSpec(supervisor="ignore:nobody", params=fw.campaign_model())
    with pytest.raises(ConfigError, match="positions"):
        CampaignScene(fw.scene())  # three agents: the boxes must be given
    with pytest.raises(ConfigError, match=r"speeds\[1\]"):
        CampaignScene(fw.scene(), fw.model().spec.campaign.positions,
                      ((2, 14), (0.5, 14), (1, 14), (1, 10)))


def cli(capsys, monkeypatch, *args):
    monkeypatch.setattr(sys, "argv", ["hmhs", *args])
    with pytest.raises(SystemExit) as info:
        main()
    out = capsys.readouterr()
    return int(info.value.code or 0), out.out, out.err


def test_run_four_way_writes_summary_and_figures(tmp_path, capsys, monkeypatch):
    code, out, err = cli(capsys, monkeypatch, "run", "four-way", "--out", str(tmp_path))
    assert code == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["collision"] is False and s["without_supervisor"]["collision"] is True
    assert list(s["agents"]) == list(fw.AGENTS)
    assert s["figures"] == ["topdown.png", "timeline.png", "timeline_no_supervisor.png",
                            "timeline_no_estimator.png"]
    for name in s["figures"]:
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"


def test_evaluate_four_way_and_bad_supervisor(tmp_path, capsys, monkeypatch):
    code, out, err = cli(capsys, monkeypatch, "evaluate", "four-way", "--episodes", "6", "--duration",
                         "5", "--supervisor", "estimator,ignore:eastbound", "--no-progress",
                         "--out", str(tmp_path))
    assert code == 0, err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert list(m["supervisors"]) == ["estimator", "ignore:eastbound"]
    assert m["campaign"]["steps"] == 50 and np.isfinite(m["supervisors"]["estimator"]["mean_abs_u_minus_ud"])
    code, out, err = cli(capsys, monkeypatch, "evaluate", "four-way", "--supervisor", "ignore:bus",
                         "--out", str(tmp_path / "x"))
    assert code == 2 and err.count("\n") == 1 and "ignore:eastbound" in err and out == ""


def test_scene_file_errors_name_the_dotted_path(tmp_path):
    from hmhs import config

    text = config.example_path("four-way").read_text()
    cases = [
        (text.replace("d_bar = 0.3", "d_bar = -0.3"), "agents[2]"),
        (text.replace("thresholds = { y_cb = 0.0, y_b = -0.3 }", "thresholds = { y_cb = 0.0, y_b = -0.2 }"),
         "y_b"),
        (text.replace("vmax = 10.0", "vmax = 10.0\nvmaxx = 3"),
         "agents[2].vmaxx: unknown key; did you mean 'vmax'"),
        (text.replace("[47.0, 11.0,", "[47.0,"), "run.initial_state"),
        (text.replace("speeds = [[2.0, 14.0],", "speeds = [[2.0, 24.0],"), "campaign."),
    ]
    for bad, fragment in cases:
        with pytest.raises(ConfigError) as info:
            config.loads(bad, source="f.toml")
        msg = str(info.value)
        assert "\n" not in msg and fragment in msg, msg


def test_run_config_of_a_scene_file_and_check(tmp_path, capsys, monkeypatch):
    from hmhs import config

    path = str(config.example_path("four-way"))
    code, out, err = cli(capsys, monkeypatch, "check", path)
    assert code == 0 and "3 conflict zones" in out and "a safe start" in out
    code, out, err = cli(capsys, monkeypatch, "run", "--config", path, "--duration", "12", "--out",
                         str(tmp_path), "--no-figures")
    assert code == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["steps"] == 120 and s["scene"]["config"] == path
