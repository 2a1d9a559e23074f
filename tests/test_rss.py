"""The RSS supervisor (hmhs.integrations.rss) on the real ad_rss library.

The hand-checked constellations compute RSS's distances independently from the formulas of
Shalev-Shwartz, Shammah and Shashua (2017), "On a Formal Model of Safe and Scalable
Self-driving Cars": the stopping distance of a vehicle that accelerates at ``a_max`` during the
response time ``ρ`` and then brakes at ``b_min``, and the longitudinal safe distance
``d_min = v_r ρ + a_max ρ²/2 + (v_r + ρ a_max)² / (2 b_min) − v_f² / (2 b_max)``, with the
intersection rules: a vehicle without priority is safe while it can stop before the
intersection; otherwise the one farther from the entry must keep d_min behind the other.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmhs.errors import ConfigError
from hmhs.kinematics import LongitudinalDynamics
from hmhs.scene import Agent, ConflictZone, Mode, Scene
from tests.conftest import require_extra

require_extra("ad_rss", extra="rss")

from hmhs.integrations.rss import RssSupervisor, scene_dynamics  # noqa: E402

EGO_ZONE = (100.0, 106.4)
AGENT_ZONE = (50.0, 56.4)


def one_agent_scene(k2: float = 0.0, k3: float = 0.0, modes=(0.6, 0.0, -0.6), d_bar: float = 0.4) -> Scene:
    ego = LongitudinalDynamics(vmin=0.0, vmax=14.0, k2=k2, k3=k3)
    human = Agent("cross", LongitudinalDynamics(vmin=1.0, vmax=14.0),
                  modes=tuple(Mode(n, b) for n, b in zip("acb", modes, strict=True)), d_bar=d_bar,
                  zones=(ConflictZone(ego=EGO_ZONE, agent=AGENT_ZONE),))
    return Scene(ego=ego, u_bounds=(-3.0, 1.5), agents=(human,), dt=0.1)


def stopping_distance(v: float, rho: float, a_max: float, b_min: float) -> float:
    """Distance to a standstill: ``a_max`` during ``rho``, then ``b_min`` (> 0 here)."""
    w = v + rho * a_max
    return v * rho + 0.5 * a_max * rho ** 2 + w * w / (2.0 * b_min)


def test_parameters_come_from_the_scene_bounds():
    from hmhs.examples.four_way import scene

    ego, agents = scene_dynamics(scene())
    assert (ego.response_time, ego.accel_max, ego.brake_min, ego.brake_max) == (0.1, 1.5, -3.0, -3.0)
    assert ego.max_speed == 14.0
    east, west, left = agents
    # a band [min β − d̄, max β + d̄] = [-1.0, 1.0]; braking mode b: [-1.0, -0.2]
    assert east.accel_max == pytest.approx(1.0) and east.brake_max == pytest.approx(-1.0)
    assert east.brake_min == pytest.approx(-0.2) and east.brake_min_correct == east.brake_min
    assert left.accel_max == pytest.approx(0.8) and left.brake_max == pytest.approx(-0.8)
    assert left.max_speed == 10.0 and west.response_time == 0.1
    # drag and friction: the ego's accelerations k1 u - k2 v^2 - k3 at the speed bounds
    ego2, _ = scene_dynamics(one_agent_scene(k2=0.001, k3=0.1), other_response_time=1.0)
    assert ego2.accel_max == pytest.approx(1.5 - 0.1)
    assert ego2.brake_min == pytest.approx(-3.1)
    assert ego2.brake_max == pytest.approx(-3.1 - 0.001 * 14.0 ** 2)
    assert scene_dynamics(one_agent_scene(), other_response_time=1.0)[1][0].response_time == 1.0


def test_a_braking_mode_that_does_not_decelerate_is_refused():
    with pytest.raises(ConfigError, match="braking mode"):
        scene_dynamics(one_agent_scene(modes=(0.6, 0.0, -0.3), d_bar=0.4))
    with pytest.raises(ConfigError, match="rss.priorities"):
        RssSupervisor(one_agent_scene(), {"nobody": "ego"})
    with pytest.raises(ConfigError, match="must be one of"):
        RssSupervisor(one_agent_scene(), "left")
    with pytest.raises(ConfigError, match=r"rss.vehicle_length: must lie in \[0, 6.39"):
        RssSupervisor(one_agent_scene(), vehicle_length=6.4)
    from hmhs.errors import StateError

    sup = RssSupervisor(one_agent_scene())
    with pytest.raises(StateError, match="episode"):
        sup.restriction([0.0, 1.0, 0.0, 1.0], episode=1)
    with pytest.raises(StateError, match="state: must be 4 finite numbers"):
        sup.restriction([0.0, float("nan"), 0.0, 1.0])


@pytest.mark.parametrize("margin", [0.05, -0.05])
def test_hand_checked_stop_before_the_intersection(margin):
    """Same priority: the ego is safe while it can stop before the zone (other cannot stop)."""
    sup = RssSupervisor(one_agent_scene())
    v = 11.0
    d = stopping_distance(v, 0.1, 1.5, 3.0)          # 1.1 + 0.0075 + 11.15^2 / 6 = 21.8279...
    assert d == pytest.approx(21.82791666, abs=1e-6)
    # the other, 40 m before its entry at 10 m/s, needs ~256 m to stop (b_min = 0.2): it is the
    # follower in the intersection-centric order and far too close, and the two overlap in time
    x = [EGO_ZONE[0] - d - margin, v, AGENT_ZONE[0] - 40.0, 10.0]
    r = sup.restriction(x)
    (st,) = r.states
    assert r.is_safe is (margin > 0)
    if margin > 0:
        assert st.evaluator == "IntersectionOtherPriorityEgoAbleToStop"
        assert st.safe_distance == pytest.approx(d, abs=1e-6)
        assert st.current_distance == pytest.approx(d + margin, abs=1e-6)
        assert (r.u_low, r.u_high) == (-3.0, 1.5)
        assert sup.decide(None, x, 0.7).u == 0.7
    else:  # no earlier safe state: RSS brakes at brake_min (= u_L here)
        assert st.evaluator == "IntersectionOverlap" and st.response == "BrakeMin"
        assert (r.accel_low, r.accel_high) == (-3.0, -3.0)
        assert r.dangerous == (0,)


@pytest.mark.parametrize("margin", [0.05, -0.05])
def test_hand_checked_longitudinal_safe_distance(margin):
    """Neither can stop before the zone; the other is nearer to its entry: the ego must keep
    d_min behind it as on one lane (the library's IntersectionOtherInFront rule)."""
    sup = RssSupervisor(one_agent_scene())
    v_r, v_f = 8.0, 2.0
    # following ego: a_max = 1.5, b_min = 3; leading agent: b_max = |β_b − d̄| = 1.0
    d_min = v_r * 0.1 + 0.5 * 1.5 * 0.1 ** 2 + (v_r + 0.1 * 1.5) ** 2 / (2 * 3.0) - v_f ** 2 / (2 * 1.0)
    assert d_min == pytest.approx(9.8779167, abs=1e-6)  # 0.8 + 0.0075 + 8.15^2 / 6 - 2
    e_ego = 11.0  # < the ego's stopping distance 11.878...: it cannot stop before its entry
    assert e_ego < stopping_distance(v_r, 0.1, 1.5, 3.0)
    e_other = e_ego - d_min - margin  # the other's stopping distance (b_min = 0.2) is ~11.2 m
    assert 0 < e_other < stopping_distance(v_f, 0.1, 1.0, 0.2)
    x = [EGO_ZONE[0] - e_ego, v_r, AGENT_ZONE[0] - e_other, v_f]
    r = sup.restriction(x)
    (st,) = r.states
    if margin > 0:
        assert r.is_safe and st.evaluator == "IntersectionOtherInFront"
        assert st.safe_distance == pytest.approx(d_min, abs=1e-6)
        assert st.current_distance == pytest.approx(d_min + margin, abs=1e-6)
    else:  # too close, and the other (which can only leave after the ego arrives) overlaps in time
        assert not r.is_safe and st.evaluator == "IntersectionOverlap"
        assert r.accel_high == -3.0 and r.u_high == -3.0


def test_priority_selects_whose_ability_to_stop_counts():
    """The ego cannot stop before its entry; the other, 300 m before its entry at 10 m/s, can
    (b_min = 0.2: 256.03 m). Without ego priority only the ego's ability counts, and the
    intersection-centric order (the ego is nearer its entry) asks the other to keep d_min."""
    v, v_o, e_o = 11.0, 10.0, 300.0
    d = stopping_distance(v, 0.1, 1.5, 3.0)
    x = [EGO_ZONE[0] - d + 0.05, v, AGENT_ZONE[0] - e_o, v_o]
    other_stop = stopping_distance(v_o, 0.1, 1.0, 0.2)
    assert other_stop == pytest.approx(256.03, abs=1e-9)  # 1 + 0.005 + 10.1^2 / 0.4 and other_stop < e_o
    for prio in ("ego", "same"):
        r = RssSupervisor(one_agent_scene(), prio).restriction(x)
        (st,) = r.states
        assert r.is_safe and st.evaluator == "IntersectionEgoPriorityOtherAbleToStop"
        assert st.safe_distance == pytest.approx(other_stop, abs=1e-6)
    r = RssSupervisor(one_agent_scene(), "object").restriction(x)
    (st,) = r.states
    # follower = the other (a_max 1, b_min 0.2), leader = the ego (b_max 3)
    d_min = other_stop - v ** 2 / (2 * 3.0)
    assert r.is_safe and st.evaluator == "IntersectionEgoInFront"
    assert st.safe_distance == pytest.approx(d_min, abs=1e-6)
    assert st.current_distance == pytest.approx(e_o - (d - 0.05), abs=1e-6)


def test_decisions_clip_exactly_to_rss_restriction():
    """u = clip(u_d, input range of RSS's longitudinal acceleration range at the current speed)."""
    scene = one_agent_scene(k2=0.001, k3=0.1)
    a, b = RssSupervisor(scene), RssSupervisor(scene)
    rng = np.random.default_rng(4)
    seen_override = seen_pass = 0
    for _ in range(300):
        x = [rng.uniform(60.0, 106.0), rng.uniform(0.0, 14.0), rng.uniform(20.0, 56.0),
             rng.uniform(1.0, 14.0)]
        ud = float(rng.uniform(-3.0, 1.5))
        r = a.restriction(x)
        dec = b.decide(None, x, ud)
        e = scene.ego
        shift = e.k2 * x[1] ** 2 + e.k3
        lo = min(max((r.accel_low + shift) / e.k1, -3.0), 1.5)
        hi = min(max((r.accel_high + shift) / e.k1, -3.0), 1.5)
        assert (r.u_low, r.u_high) == (lo, hi)
        assert dec.u == min(max(ud, lo), hi)
        assert dec.overridden == (dec.u != ud)
        bounds = scene_dynamics(scene)[0]
        assert r.accel_low == bounds.brake_max
        if r.is_safe:
            assert r.accel_high == bounds.accel_max
        else:  # BrakeMin, or None when an earlier safe state puts the duty on the other
            assert r.accel_high in (bounds.accel_max, bounds.brake_min)
        seen_override += dec.overridden
        seen_pass += not dec.overridden
    assert seen_override > 10 and seen_pass > 10  # both branches exercised


def test_batch_runs_one_rss_state_per_episode():
    from hmhs.examples.four_way import scene

    sc = scene()
    rng = np.random.default_rng(0)
    batch = RssSupervisor(sc)
    singles = [RssSupervisor(sc) for _ in range(3)]
    x = np.column_stack([rng.uniform(70, 100, 3), rng.uniform(2, 14, 3)] +
                        [c for _ in range(3) for c in (rng.uniform(80, 100, 3), rng.uniform(1, 10, 3))])
    for _ in range(20):
        ud = rng.uniform(-1.0, 1.5, 3)
        u, ov = batch.decide_batch(np.zeros((3, 3), dtype=int), x, ud)
        ref = [s.decide(None, x[j], ud[j]) for j, s in enumerate(singles)]
        assert u.tolist() == [d.u for d in ref] and ov.tolist() == [d.overridden for d in ref]
        x[:, 0] += 0.1 * x[:, 1]
        x[:, 2::2] += 0.1 * x[:, 3::2]
    assert batch.batch == 3


def test_rss_runs_in_a_scene_campaign_on_the_same_episodes(monkeypatch):
    from hmhs.campaign import core
    from hmhs.campaign.runner import CampaignSpec, run_campaign
    from hmhs.examples import four_way as fw

    assert "rss" not in core.check_supervisors("all")
    spec = CampaignSpec(episodes=12, seed=2, chunk_size=12, duration=20.0, params=fw.campaign_model(),
                        supervisors="estimator,rss,none")
    m = run_campaign(spec).metrics
    assert list(m["supervisors"]) == ["none", "estimator", "rss"]
    assert m["supervisors"]["rss"]["estimator"] is None
    comp = m["rss_comparison"]
    assert comp["status"] in ("holds", "contradicted", "not significant")
    assert comp["collisions"]["episodes"] == m["supervisors"]["rss"]["safe_start_episodes"]
    assert "estimator<rss (override step share)" in m["ordering_checks"]
    # the same episodes: the driver alone and rss see one initial state set, and rss did decide
    assert m["supervisors"]["rss"]["override_step_share"] > 0
    with pytest.raises(ConfigError, match="exact readings"):
        from hmhs.measurement import ErrorSetting, MeasurementModel

        noisy = ErrorSetting(MeasurementModel(position_error=0.1))
        run_campaign(dataclasses.replace(spec, measurement=noisy))
    monkeypatch.setitem(core.PLUGIN_SUPERVISORS, "rss", "hmhs_no_such_module:build")
    with pytest.raises(ConfigError, match=r"needs the rss extra: pip install 'hmhs\[rss\]'"):
        run_campaign(spec)
    with pytest.raises(ConfigError, match=r"needs the rss extra"):  # before any work
        dataclasses.replace(spec, seed=3)


def test_sumo_priorities_follow_the_junctions_right_of_way():
    require_extra("libsumo", extra="sumo")
    from hmhs.integrations.rss.sumo import junction_priorities
    from hmhs.integrations.sumo.episode import FOE_ROUTES

    # the shipped network: the north-south road (the ego's) is the major road (state "M")
    assert junction_priorities() == {r: "ego" for r in FOE_ROUTES}
    # seen from a foe's route, the ego's route has the right of way
    assert junction_priorities(ego_route="cross_we", foe_routes=("ego",)) == {"ego": "object"}
    # opposite straight crossings of the minor road do not conflict: neither forbids the other
    assert junction_priorities(ego_route="cross_we", foe_routes=("cross_ew",)) == {"cross_ew": "same"}


def test_sumo_campaign_runs_rss_on_the_same_episodes():
    require_extra("libsumo", extra="sumo")
    from hmhs.integrations.sumo.campaign import SumoCampaignSpec, campaign_metrics, run_chunk

    spec = SumoCampaignSpec(episodes=4, seed=1, chunk_size=4, duration=12.0, supervisors=("hmhs", "rss"))
    chunk = run_chunk(spec, 0)
    m = campaign_metrics(spec, [chunk])
    assert set(m["supervisors"]) == {"hmhs", "rss"}
    comp = m["rss_comparison"]
    assert comp["claim"] == "hmhs overrides less than rss at no more collisions"
    assert comp["collisions"]["episodes"] == 4
    assert comp["status"] in ("holds", "contradicted", "not significant")
    assert chunk["results"]["rss"]["steps"].sum() > 0


def test_cli_evaluate_lists_rss_beside_hmhs(tmp_path):
    import json
    import os
    import subprocess
    import sys

    out = tmp_path / "ev"
    env = dict(os.environ, MPLBACKEND="Agg")
    res = subprocess.run(
        [sys.executable, "-m", "hmhs.cli", "evaluate", "four-way", "--episodes", "4", "--chunk-size", "4",
         "--duration", "5", "--supervisor", "estimator,rss", "--out", str(out), "--no-progress"],
        capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "claim 'hmhs overrides less than rss at no more collisions'" in res.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert list(m["supervisors"]) == ["estimator", "rss"]
    assert m["rss_comparison"]["claim"] == "hmhs overrides less than rss at no more collisions"
    assert "| rss |" in (out / "table.md").read_text()
    bad = subprocess.run([sys.executable, "-m", "hmhs.cli", "evaluate", "four-way", "--supervisor", "rsss",
                          "--out", str(tmp_path / "bad")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and "rss" in bad.stderr and "Traceback" not in bad.stderr
