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


def _public_estimates(scene, x):
    """Per reading ``x[k]`` (SUMO's, the foes' speeds clipped to range), the joint estimate and
    the flags of the library's own pieces: per foe an ``OnlineEstimate`` with the scene's
    detection rule (Def. 10, Sec. VIII) and the :class:`EstimateMonitor` test of the estimate in
    force. A foe is flagged at its first failed step and carries the envelope estimate (every
    mode plus ``envelope``) from then on. Returns the estimates, the flags (steps, N) and each
    foe's flag step (None: never)."""
    from hmhs.estimator import OnlineEstimate
    from hmhs.integrations.sumo.supervision import EstimateMonitor

    n = scene.n_agents
    online = [OnlineEstimate(scene.estimators[i], scene.detection_rule(i)) for i in range(n)]
    mon = EstimateMonitor(scene)
    vmax = np.array([a.dynamics.vmax for a in scene.agents])
    full = [frozenset(m.name for m in a.modes) for a in scene.agents]
    flag_k: list[int | None] = [None] * n
    prev = None
    estimates, flags = [], np.zeros((len(x), n), dtype=bool)
    for k in range(len(x)):
        v = np.clip(x[k, 3::2], 0.0, vmax)
        bad = mon.update(v)
        est = [online[i].update(v[i : i + 1]) for i in range(n)]
        for i in range(n):
            if prev is not None and flag_k[i] is None and bad[prev[i]][i]:
                flag_k[i] = k
        prev = [scene.estimators[i].modes[int(est[i][0])] for i in range(n)]
        estimates.append(tuple(full[i] if flag_k[i] is not None else prev[i] for i in range(n)))
        flags[k] = [f is not None for f in flag_k]
    return estimates, flags, flag_k


def test_fused_step_estimates_and_flags_match_the_public_estimator_and_monitor(setup, session):
    """The one-kernel step against the library's own pieces (:func:`_public_estimates`),
    replayed on SUMO's readings. Chunk 1, episode 17 has a yielder that sets off again (a
    flag)."""
    ctl = setup.controller("hmhs")
    r = session.run(_campaign_episode(1, 17), ctl, setup.driver)
    estimates, flags, flag_k = _public_estimates(setup.scene, r.x[: len(r.u)])
    for k in range(len(r.u)):
        assert r.estimate[k] == estimates[k], k
        np.testing.assert_array_equal(r.extra[k]["flags"], flags[k], err_msg=str(k))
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


#: The controller's public per-episode counters, one per SUMO-specific branch of its step.
_COUNTERS = ("keep_clear_steps", "guard_steps", "reanchor_steps", "clamp_steps", "overshoot_steps",
             "capped", "gap_exceeded")


class _StepRecorder:
    """A :class:`FallbackController` in an episode, keeping per step which of its counters moved
    and the windows it decided with (the kernel's scratch arrays: the step exposes no public
    view of them)."""

    def __init__(self, ctl):
        self.ctl = ctl
        self.branches: list[dict[str, int]] = []
        self.windows: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self):
        self.ctl.reset()
        self.branches.clear()
        self.windows.clear()

    def step(self, x, u_desired):
        before = [getattr(self.ctl, c) for c in _COUNTERS]
        s = self.ctl.step(x, u_desired)
        self.branches.append({c: getattr(self.ctl, c) - b for c, b in zip(_COUNTERS, before, strict=True)})
        self.windows.append((self.ctl._Zf[0].copy(), self.ctl._Zf[1].copy()))
        return s


def _python_step(setup, ctl, est, x, xp, up, delta, ud):
    """One step of :class:`FallbackController` (its class docstring) written with the library's
    public Python pieces: ``sup.windows`` (Lemma 1) plus the keep-clear rule, and
    ``sup.decide_windows`` for every decision (the guarded one: AFTER constraints tested
    ``STOP_GUARD`` ahead; full braking if it passes the plain test; else the plain decision).
    ``x``: this step's reading, ``xp``/``up``: the previous reading and applied input (None at
    the first step), ``delta``: Δ after the previous step. Returns the step's numbers (with
    ``applied``: which decision of the guarded one was applied, and ``reanchor_refused``) and
    the branches it took (per counter of the controller, 0 or 1)."""
    from hmhs.integrations.sumo.supervision import STOP_GUARD
    from hmhs.kinematics import advance

    scene, sup, dt = setup.scene, setup.scene.supervisor(), setup.dt
    ul = sup.u_bounds[0]
    hit = dict.fromkeys(_COUNTERS, 0)
    if xp is not None:  # SUMO's ego displacement against the model's under the applied input
        v0 = xp[1]
        model_dp = v0 * dt + 0.5 * up * dt * dt if v0 + up * dt >= 0 else v0 * v0 / (2.0 * -up)
        # the model's motion (saturated at standstill) as hmhs.kinematics.advance gives it: the
        # same closed form, other rounding (measured: at most 2.2e-16 m, on 115 of 521 steps)
        assert abs(model_dp - float(advance(scene.ego, 0.0, v0, up, dt)[0])) <= 1e-15
        delta += (x[0] - xp[0]) - model_dp
        hit["gap_exceeded"] = int(delta > ctl.gap)
    xm = x.copy()
    xm[1::2] = np.clip(xm[1::2], 0.0, [scene.ego.vmax, *(a.dynamics.vmax for a in scene.agents)])
    xm[0] -= delta
    delta_in = delta
    t_in, t_out = sup.windows(est, xm)
    stops = (t_in == np.inf) & (t_out == np.inf)  # the foe stops before the zone: keep clear
    if ctl.keep_clear and stops.any():
        t_in[stops] = np.maximum(scene.horizon, sup.windows(scene.initial_estimate, xm)[0][stops])
        hit["keep_clear_steps"] = 1
    how = []  # which decision of the guarded one each call took

    def guarded(p, v, u_d):
        d = sup.decide_windows(t_in, t_out, (p, v), (p + STOP_GUARD, v), u_d)
        if d.margin >= 0.0:
            how.append("guard_passed")
            return d.u, d.overridden, d.margin, False
        b = sup.decide_windows(t_in, t_out, (p, v), (p, v), ul)
        if not b.overridden and b.margin >= 0.0:
            how.append("full_braking")
            return ul, ul != u_d, b.margin, True
        how.append("plain")
        d = sup.decide_windows(t_in, t_out, (p, v), (p, v), u_d)
        return d.u, d.overridden, d.margin, True

    p, v = xm[0], xm[1]
    decided = False
    if ctl.standstill and delta > STOP_GUARD:  # re-anchoring: the model's ego at SUMO's position
        u, o, m, g = guarded(x[0], v, ud)
        if not g:
            delta, p, decided = 0.0, x[0], True
            hit["reanchor_steps"] = 1
    if not decided:
        u, o, m, g = guarded(p, v, ud)
    applied = how[-1]
    hit["guard_steps"] = int(g)
    inside = m < 0.0
    # the class docstring's claim: every applied input passes the plain test (also the plain
    # public decision where no keep-clear window is in force) unless no input does: then eq. (4)
    if inside:
        assert u in sup.u_bounds
    else:
        assert not sup.decide_windows(t_in, t_out, (p, v), (p, v), u).overridden
        if not (ctl.keep_clear and stops.any()):
            assert not sup.decide(est, np.r_[p, xm[1:]], u).overridden
    cap = (setup.ego_vmax - v) / dt
    if u > cap:
        u = cap
        hit["capped"] = 1
    if ctl.standstill and v > 0.0 and v + u * dt < 0.0:  # stops inside the step
        u2 = -v / dt
        _, o2, _, g2 = guarded(p, v, u2)
        if not g2 and not o2:
            u = u2
            hit["clamp_steps"] = 1
        else:
            hit["overshoot_steps"] = 1
    return {"u": u, "overridden": o, "margin": m, "in_capture": inside, "delta": delta,
            "delta_in": delta_in, "x_model": xm, "windows": (t_in, t_out),
            "stopping_foe": bool(stops.any()), "applied": applied,
            "reanchor_refused": ctl.standstill and delta_in > STOP_GUARD and not decided}, hit


#: Episodes of the docs/sumo.md campaigns (chunk, index), the controller's options, and the
#: branches of the step each must exercise (controller counters, plus ``delta``: steps decided
#: with Δ > 0, ``stopping_foe``: steps with a foe that stops before its zone, the case the
#: keep-clear rule changes, ``in_capture``: eq. (4) steps, and which decision of the guarded one
#: was applied). Chunk 1, episode 17: a yielder stopped before its zone while the ego waits
#: (keep-clear), one standstill that overshoots; without the rule the state enters the capture
#: set (7 steps of eq. (4)) and SUMO's foe 3 hits the ego at 7.9 s; chunk 24, episode 11: three standstills
#: (re-anchoring; without the standstill rules Δ exceeds the gap); chunk 2, episode 20: a stop
#: inside a step applied as the stop at its end. No episode caps the input at vmax (the driver
#: wants 15 m/s, the model's ego saturates at 25 m/s).
_REPLAYS = [
    (1, 17, {}, ("keep_clear_steps", "guard_steps", "full_braking", "overshoot_steps", "delta")),
    (1, 17, {"keep_clear": False}, ("stopping_foe", "guard_steps", "plain", "in_capture")),
    (24, 11, {}, ("keep_clear_steps", "reanchor_steps", "reanchor_refused", "overshoot_steps",
                  "delta")),
    (24, 11, {"standstill": False}, ("gap_exceeded", "delta")),
    (2, 20, {}, ("clamp_steps", "reanchor_steps", "overshoot_steps")),
]


@pytest.mark.parametrize("chunk, index, options, branches", _REPLAYS)
def test_fused_step_windows_and_decisions_match_the_public_supervisor(setup, session, chunk, index,
                                                                      options, branches):
    """The one-kernel step's windows and decisions against :func:`_python_step` (the step
    written with the public supervisor's ``windows`` and ``decide_windows``), replayed step by
    step on SUMO's readings of a real episode: applied input, overridden flag, margin,
    in-capture flag and Δ equal bit for bit, the windows it decided with are equal (also
    through the public ``FallbackController.windows``), and each step takes the same
    SUMO-specific branches (the controller's counters, per step). The windows are the same
    Lemma 1 kernel both ways; the step decides with the ``reference`` plan kernels, the public
    supervisor with the ``fast`` ones, documented to give the same decisions bit for bit (so
    this checks that too). The estimate fed to :func:`_python_step` is the public estimator's
    and monitor's (:func:`_public_estimates`), checked against the step's own; a flagged foe's
    ``flag_captured`` is the in-capture flag of its flag step."""
    from hmhs.integrations.sumo.supervision import FallbackController

    sup = setup.scene.supervisor()
    ctl = FallbackController(setup.scene, setup.ego_vmax, gap=setup.gap, **options)
    rec = _StepRecorder(ctl)
    r = session.run(_campaign_episode(chunk, index), rec, setup.driver)
    estimates, flags, flag_k = _public_estimates(setup.scene, r.x[: len(r.u)])
    delta = 0.0
    totals = dict.fromkeys((*_COUNTERS, "delta", "stopping_foe", "guard_passed",
                            "full_braking", "plain", "reanchor_refused", "in_capture"), 0)
    for k in range(len(r.u)):
        assert r.estimate[k] == estimates[k], k
        want, hit = _python_step(setup, ctl, estimates[k], r.x[k], r.x[k - 1] if k else None,
                                 r.u[k - 1] if k else None, delta, r.u_desired[k])
        delta = want["delta"]
        got = {"u": r.u[k], "overridden": r.overridden[k], "margin": r.extra[k]["margin"],
               "in_capture": r.extra[k]["in_capture"], "delta": r.extra[k]["delta"]}
        for name, val in got.items():
            assert val == want[name], (k, name, val, want[name], r.x[k])
        for a, b in zip(rec.windows[k], want["windows"], strict=True):
            np.testing.assert_array_equal(a, b, err_msg=str(k))
        for a, b in zip(ctl.windows(sup.estimate_index(estimates[k]), want["x_model"]),
                        want["windows"], strict=True):  # the public view of the same windows
            np.testing.assert_array_equal(a, b, err_msg=str(k))
        assert rec.branches[k] == hit, k
        for c in _COUNTERS:
            totals[c] += hit[c]
        totals["delta"] += want["delta_in"] > 0.0
        totals["stopping_foe"] += want["stopping_foe"]
        totals[want["applied"]] += 1
        totals["reanchor_refused"] += want["reanchor_refused"]
        totals["in_capture"] += want["in_capture"]
    # a flagged foe records whether its flag came with the state in the capture set
    assert ctl.flag_captured == [None if f is None else r.extra[f]["in_capture"] for f in flag_k]
    assert all(totals[b] > 0 for b in branches), totals
