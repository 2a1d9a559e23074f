"""SUMO integration with the hmhs supervisor, on the real engine (libsumo; seconds).

Skips on a developer machine without libsumo; fails in CI (HMHS_REQUIRE_EXTRAS=1).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("libsumo", extra="sumo")

from hmhs.integrations.sumo.campaign import SumoCampaignSpec, campaign_metrics, run_chunk  # noqa: E402
from hmhs.integrations.sumo.episode import EpisodeSpec, SumoSession  # noqa: E402
from hmhs.integrations.sumo.supervision import (  # noqa: E402
    fourway_setup,
    stop_overshoot,
    violations,
)

#: The episode of ``hmhs sumo run``: a driver who ignores the right of way from the west.
SPEC = EpisodeSpec(seed=7, ego_pos=100.0, ego_speed=12.0,
                   foe_types=("ignore_foe", "brisk_yield", "calm_yield"),
                   foe_pos=(97.0, 95.0, 150.0), foe_speed=(13.0, 12.0, 6.0), duration=20.0)


@pytest.fixture(scope="module")
def setup():
    return fourway_setup(0.1)


@pytest.fixture(scope="module")
def session(setup):
    return SumoSession(dt=setup.dt, zones_end=setup.zones_end)


def test_scene_is_calibrated_and_zones_come_from_the_geometry(setup):
    scene = setup.scene
    assert scene.n_agents == 3 and scene.dt == 0.1
    assert scene.initial_estimate == (frozenset({"go", "yield"}),) * 3
    b = scene.accel_bounds[0]
    assert b[frozenset({"go", "yield"})] == pytest.approx((-4.5, 2.6))
    assert b[frozenset({"yield"})] == pytest.approx((-4.5, -0.6))
    assert b[frozenset({"go", "yield", "envelope"})] == pytest.approx((-9.0, 2.6))
    gap = stop_overshoot(-6.0, 0.1) * 2
    assert gap == pytest.approx(0.015)
    assert setup.zones[0].ego[0] == pytest.approx(196.525 - gap)


def test_unsupervised_collides_and_hmhs_does_not_as_sumo_sees_it(setup, session):
    alone = session.run(SPEC, None, setup.driver)
    assert alone.collision is not None and alone.collision["with"] == "foe1"
    r = session.run(SPEC, setup.controller("hmhs"), setup.driver)
    assert r.collision is None and r.crossing_time is not None
    assert r.overridden.any()
    # the yielders are recognised: some estimate shrinks to {yield}
    assert any(e[1] == frozenset({"yield"}) for e in r.estimate)
    # every foe that left the bounds the supervisor used was flagged by the online monitor
    # (here the calm left-turner sets off again while the ego has not yet cleared its zone)
    v = violations(r, setup)
    assert np.all(v["flagged"][v["steps"] > 0])
    # the ego SUMO moved is the model's up to the derived stop overshoot
    assert max(abs(e["delta"]) for e in r.extra) <= setup.gap + 1e-9


def test_sumo_stopping_step_overshoots_the_model_by_at_most_the_bound(session, setup):
    class Brake:
        def reset(self):
            pass

        def step(self, x, u_desired):
            class R:
                u, overridden = -6.0, False

            return R()

    spec = EpisodeSpec(seed=1, ego_pos=150.0, ego_speed=2.1, foe_types=("calm_yield",) * 3,
                       foe_pos=(20.0, 20.0, 20.0), foe_speed=(5.0, 5.0, 5.0), duration=1.0)
    r = session.run(spec, Brake(), setup.driver)
    p, v = r.x[:, 0], r.x[:, 1]
    k = int(np.flatnonzero(v == 0.0)[0])  # the step in which the ego came to a standstill
    sumo = p[k] - p[k - 1]
    model = v[k - 1] ** 2 / 12.0
    assert sumo == pytest.approx(v[k - 1] * 0.05, abs=1e-9)  # SUMO: the average speed over the step
    assert 0.0 <= sumo - model <= stop_overshoot(-6.0, 0.1) + 1e-12


def test_campaign_chunks_are_deterministic_and_metrics_complete():
    spec = SumoCampaignSpec(episodes=3, seed=5, chunk_size=2, duration=12.0)
    a = [run_chunk(spec, i) for i in range(spec.chunks)]
    b = run_chunk(spec, 1)
    for name in spec.supervisors:
        for key, val in a[1]["results"][name].items():
            if key.endswith("seconds"):  # wall times
                continue
            np.testing.assert_array_equal(val, b["results"][name][key], err_msg=f"{name}.{key}")
    m = campaign_metrics(spec, a)
    assert m["episodes"] == 3 and set(m["supervisors"]) == {"hmhs", "unaware", "none"}
    json.dumps(m, default=float)  # serialisable
    assert m["supervisors"]["none"]["override_steps"] == 0


def _cli(capsys, monkeypatch, *args):
    from tests.test_app import cli  # the suite's one CLI runner

    return cli(capsys, monkeypatch, *args)


def test_cli_sumo_run_writes_summary_and_figures(tmp_path, capsys, monkeypatch):
    code, out, err = _cli(capsys, monkeypatch, "sumo", "run", "--out", str(tmp_path), "--duration", "10")
    assert code == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["runs"]["none"]["collision"]["with"] == "foe1"
    assert summary["runs"]["hmhs"]["collision"] is None
    for kind in ("hmhs", "unaware", "none"):
        for what in ("snapshots", "timeline"):
            assert (tmp_path / f"{what}_{kind}.png").stat().st_size > 10_000
    assert "hmhs" in out and "collision" in out
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert prov["command"] == "sumo run" and prov["status"] == "completed"
    assert prov["seeds"] == {"sumo": 7} and "summary.json" in prov["outputs"]


def test_cli_sumo_evaluate_writes_provenance(tmp_path, capsys, monkeypatch):
    code, out, err = _cli(capsys, monkeypatch, "sumo", "evaluate", "--episodes", "1", "--duration", "3",
                          "--seed", "4", "--out", str(tmp_path))
    assert code == 0, err
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert prov["command"] == "sumo evaluate" and prov["status"] == "completed"
    assert prov["seeds"]["campaign"] == 4 and len(prov["seeds"]["chunks"]) == 1
    assert prov["parameters"]["episodes"] == 1 and "metrics.json" in prov["outputs"]


def test_cli_sumo_evaluate_runs_the_chosen_supervisors(tmp_path, capsys, monkeypatch):
    code, out, err = _cli(capsys, monkeypatch, "sumo", "evaluate", "--episodes", "2", "--duration", "3",
                          "--supervisors", "hmhs-no-monitor, none,hmhs-no-monitor", "--out", str(tmp_path))
    assert code == 0, err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert list(m["supervisors"]) == ["hmhs-no-monitor", "none"]
    assert "intent_saves" not in m  # needs both hmhs and unaware


@pytest.mark.parametrize("args, field", [
    (["sumo", "evaluate", "--supervisors", "hmhs,bogus"], "supervisors"),
    (["sumo", "evaluate", "--supervisors", " , "], "supervisors"),
    (["sumo", "evaluate", "--supervisors", "hmhs-ignore-errors"], "supervisors"),
    (["sumo", "run", "--duration", "0"], "--duration"),
    (["sumo", "evaluate", "--episodes", "0"], "--episodes"),
    (["sumo", "evaluate", "--workers", "-1"], "--workers"),
    (["sumo", "run", "--replay", "1:25:x:3"], "--replay"),
    (["sumo", "run", "--replay", "1:25:0:25"], "--replay"),
])
def test_cli_sumo_bad_input_one_line_exit_2(tmp_path, capsys, monkeypatch, args, field):
    code, _, err = _cli(capsys, monkeypatch, *args, "--out", str(tmp_path / "o"))
    assert code == 2 and err.count("\n") == 1 and field in err


def test_cli_sumo_unwritable_out_exits_2_before_sumo(tmp_path, capsys, monkeypatch):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = _cli(capsys, monkeypatch, "sumo", "run", "--out", str(f / "sub"))
    assert code == 2 and "--out" in err and not (tmp_path / "file" / "sub").exists()


def test_cli_sumo_help_names_the_extra(capsys, monkeypatch):
    code, out, _ = _cli(capsys, monkeypatch, "sumo", "--help")
    assert code == 0 and "hmhs[sumo]" in out  # not eaten as rich markup


def _campaign_episode(chunk, index):
    """Episode ``index`` of chunk ``chunk`` of the campaigns of docs/sumo.md (seed 20261216,
    chunks of 25: the chunk seeds do not depend on the number of episodes)."""
    from hmhs.integrations.sumo.campaign import chunk_episodes

    return chunk_episodes(SumoCampaignSpec(episodes=2000, seed=20261216, chunk_size=25, duration=20.0),
                          chunk)[index]


def test_keep_clear_window_moves_the_stop_before_the_zone_of_a_yielder(setup):
    """A foe estimated {yield} that stops before its zone keeps the zone active with the window
    [max(H, t_in under {go, yield}), inf). The supervisor must stop the ego for the oncoming
    left-turner (foe 3, zone from 197.11 m); without the rule it brakes to a stop inside the zone
    of the stopped yielder foe 1 (from 196.51 m), with the rule before it."""
    from hmhs.integrations.sumo.supervision import FallbackController

    scene = setup.scene
    sup = scene.supervisor()
    z1, z3 = setup.zones[0].ego[0], setup.zones[2].ego[0]
    assert z1 < z3
    # ego 180 m at 14 m/s (full braking stops it at 196.33 m); foe 1 stopped at its line; foe 2
    # past its zone; foe 3 turning 12 m before its zone at 8 m/s
    x = np.array([180.0, 14.0, 192.7, 0.0, 300.0, 10.0, 185.0, 8.0])
    y, both = frozenset({"yield"}), frozenset({"go", "yield"})
    rows = sup.estimate_index((y, both, both))
    on = FallbackController(scene, setup.ego_vmax, gap=setup.gap, keep_clear=True)
    off = FallbackController(scene, setup.ego_vmax, gap=setup.gap, keep_clear=False)
    t_in, t_out = on.windows(rows, x.copy())
    t_in0, _ = sup.windows(scene.initial_estimate, x)
    assert t_in[0] == pytest.approx(max(scene.horizon, t_in0[0])) and t_out[0] == np.inf
    assert off.windows(rows, x.copy())[0][0] == np.inf

    def stop_point(u):  # u for one step, then full braking
        v1 = x[1] + u * 0.1
        return x[0] + x[1] * 0.1 + 0.5 * u * 0.01 + v1 ** 2 / 12.0

    d_on = sup.decide_windows(*on.windows(rows, x.copy()), (x[0], x[1]), (x[0], x[1]), 2.5)
    d_off = sup.decide_windows(*off.windows(rows, x.copy()), (x[0], x[1]), (x[0], x[1]), 2.5)
    assert d_on.overridden and d_off.overridden
    assert z1 < stop_point(d_off.u) <= z3 + 1e-9
    assert stop_point(d_on.u) <= z1 + 1e-9


def test_replayed_collision_now_stops_before_the_yielders_zone(setup, session):
    """The collision of the first 2000-episode campaign (chunk 1, episode 17: the ego stopped in
    the zone of a stopped yielder, which then set off): with the keep-clear rule the ego is
    never at rest inside the zone of a foe that has not passed it, and nothing collides."""
    from hmhs.integrations.sumo.campaign import rest_in_open_zone

    r = session.run(_campaign_episode(1, 17), setup.controller("hmhs"), setup.driver)
    assert r.collision is None
    assert r.x[:, 1].min() == 0.0  # it does stop
    assert rest_in_open_zone(r, setup) == 0
    # the yielder did set off again once the ego had stopped before its zone (flagged)
    assert r.extra[-1]["flags"][0]


def test_stop_guard_keeps_the_state_out_of_the_capture_set(setup, session):
    """Chunk 1, episode 21: without the stop guard, rounding of the model's ego position after a
    braking decision at the edge of the zone put the state into the capture set with no foe
    outside its model (and SUMO's ignorer then hit the ego). Now: no step in the capture set
    without a flagged foe, no collision."""
    r = session.run(_campaign_episode(1, 21), setup.controller("hmhs"), setup.driver)
    assert r.collision is None
    assert not any(e["in_capture"] and not e["flags"].any() for e in r.extra)


def test_fused_step_estimates_and_flags_match_the_public_estimator_and_monitor(setup, session):
    """The one-kernel step against the library's own pieces, replayed on SUMO's readings: per foe
    an ``OnlineEstimate`` with the scene's detection rule (Def. 10, Sec. VIII) and the
    :class:`EstimateMonitor` test of the estimate in force. A foe is flagged at its first failed
    step and carries the envelope estimate from then on. Chunk 1, episode 17 has a yielder that
    sets off again (a flag)."""
    from hmhs.estimator import OnlineEstimate
    from hmhs.integrations.sumo.supervision import EstimateMonitor

    scene = setup.scene
    ctl = setup.controller("hmhs")
    r = session.run(_campaign_episode(1, 17), ctl, setup.driver)
    n = scene.n_agents
    online = [OnlineEstimate(scene.estimators[i], scene.detection_rule(i)) for i in range(n)]
    mon = EstimateMonitor(scene)
    vmax = np.array([a.dynamics.vmax for a in scene.agents])
    flag_k = [None] * n
    prev = None
    for k in range(len(r.u)):
        v = np.clip(r.x[k, 3::2], 0.0, vmax)
        bad = mon.update(v)
        est = [online[i].update(v[i : i + 1]) for i in range(n)]
        for i in range(n):
            if prev is not None and flag_k[i] is None and bad[prev[i]][i]:
                flag_k[i] = k
        prev = [scene.estimators[i].modes[int(est[i][0])] for i in range(n)]
        for i in range(n):
            want = ctl.full if flag_k[i] is not None else prev[i]
            assert r.estimate[k][i] == want, (k, i)
    assert any(f is not None for f in flag_k)  # the test exercises a flag
    assert ctl.flag_times == [None if f is None else pytest.approx(f * setup.dt) for f in flag_k]


def test_standstills_do_not_add_up(setup, session):
    """Chunk 24, episode 11 of the 2000-episode campaign: the ego comes to a standstill three
    times before the zones. Without the standstill rules SUMO's overshoots add up beyond the
    zones' widening (Δ > gap) and the ego rests inside a real zone of a foe that has not passed;
    with them (stop at the step's end when admissible, re-anchoring Δ to 0 when the state there
    is admissible) Δ stays within one overshoot and the ego never rests in such a zone."""
    from hmhs.integrations.sumo.campaign import rest_in_open_zone
    from hmhs.integrations.sumo.supervision import FallbackController

    ep = _campaign_episode(24, 11)
    off = FallbackController(setup.scene, setup.ego_vmax, gap=setup.gap, standstill=False)
    r_off = session.run(ep, off, setup.driver)
    assert off.max_delta > setup.gap and rest_in_open_zone(r_off, setup) > 0
    on = setup.controller("hmhs")
    r_on = session.run(ep, on, setup.driver)
    assert r_on.collision is None and rest_in_open_zone(r_on, setup) == 0
    assert on.gap_exceeded == 0 and on.reanchor_steps > 0
    assert max(e["delta"] for e in r_on.extra) <= stop_overshoot(setup.driver.u_low, setup.dt) + 1e-9


def test_a_stop_inside_the_step_is_applied_as_the_stop_at_its_end(setup):
    """Far from every conflict, a desired full braking from 0.3 m/s would stop inside the step;
    SUMO moves the ego as under u' = −v/dt (stop at the step's end, average speed over the
    step), so the controller applies u' and the model tracks SUMO exactly (Δ stays 0)."""
    from hmhs.integrations.sumo.supervision import FallbackController

    ctl = FallbackController(setup.scene, setup.ego_vmax, gap=setup.gap)
    x = np.array([20.0, 0.3, 20.0, 5.0, 20.0, 5.0, 20.0, 5.0])
    u_low = setup.driver.u_low
    s = ctl.step(x, u_low)
    assert s.u == pytest.approx(-0.3 / setup.dt) and not s.overridden and ctl.clamp_steps == 1
    x2 = x.copy()
    x2[0] += 0.3 * setup.dt / 2  # SUMO's ballistic stop
    x2[1] = 0.0
    x2[2::2] += 0.5
    s2 = ctl.step(x2, u_low)
    assert abs(s2.delta) < 1e-12
    off = FallbackController(setup.scene, setup.ego_vmax, gap=setup.gap, standstill=False)
    assert off.step(x, u_low).u == u_low
    assert off.step(x2, u_low).delta == pytest.approx(0.3 * setup.dt / 2 - 0.3 ** 2 / (2 * -u_low))
