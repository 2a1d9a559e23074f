"""Measurement model, consistent boxes, robust (corner) supervision, robust estimators (issue 10)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmhs.errors import EstimatorError, ModelError, StateError
from hmhs.examples import intersection as ix
from hmhs.examples.intersection import IntersectionParams
from hmhs.kinematics import advance
from hmhs.measurement import (
    ErrorSetting,
    MeasurementModel,
    Sensor,
    SensorErrors,
    measurement_box,
    propagate_box,
)
from hmhs.supervisor.order import _admissible_one
from hmhs.supervisor.robust import RobustOrderSupervisor

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

SEED = 20261216
P = ix.IntersectionParams()


# --- the model ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"position_error": -0.1}, "position_error: must be finite and >= 0 (got -0.1)"),
        ({"speed_error": [0.1, float("nan")]}, "speed_error[1]: must be finite and >= 0"),
        ({"speed_error": "x"}, "speed_error: must be a number >= 0 or a list of them"),
        ({"measurement_delay": -1.0}, "measurement_delay: must be finite and >= 0"),
        ({"actuation_delay": True}, "actuation_delay: must be a number of seconds >= 0"),
    ],
)
def test_model_rejects_bad_fields(kwargs, message):
    with pytest.raises(ModelError) as info:
        MeasurementModel(**kwargs)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


def test_delays_must_be_multiples_of_dt():
    assert MeasurementModel(measurement_delay=0.3, actuation_delay=0.1).delay_steps(0.1) == (3, 1)
    msg = r"^measurement_delay: must be a multiple of dt = 0.1 \(seconds\) \(got 0.15\)$"
    with pytest.raises(ModelError, match=msg):
        MeasurementModel(measurement_delay=0.15).delay_steps(0.1)
    with pytest.raises(ModelError, match="position_error: must hold 1 or 2 bounds"):
        MeasurementModel(position_error=(0.1, 0.2, 0.3)).errors(2)
    assert MeasurementModel().exact and not MeasurementModel(actuation_delay=0.1).exact


def test_reading_above_vmax_within_the_error_is_accepted():
    dyn = ix.agents(P)
    e_p, e_v = MeasurementModel(0.0, 0.05).errors(2)
    y = np.array([[100.0, 10.0, 50.0, P.vmax + 0.02]])
    lo, hi = measurement_box(y, e_p, e_v, dyn)
    assert hi[0, 3] == P.vmax and lo[0, 3] == pytest.approx(P.vmax - 0.03)
    e_p, e_v = MeasurementModel(0.0, 0.01).errors(2)
    with pytest.raises(StateError, match=r"^reading\[:, 3\]: speed reading must lie within the speed error"):
        measurement_box(y, e_p, e_v, dyn)


def test_error_policies_stay_inside_the_bounds():
    m = MeasurementModel((0.1, 1.0), (0.01, 0.1))
    bound = np.array([0.1, 0.01, 1.0, 0.1])
    for policy in ("random", "bias", "adversarial"):
        errs = SensorErrors(m, 2, 50, policy, np.random.default_rng(SEED), period=4)
        e = np.stack([errs.sample(k) for k in range(12)])
        assert np.all(np.abs(e) <= bound)
    # the adversarial wave flips sign every period / 2 steps: readings 2 steps apart differ by 2 ē
    errs = SensorErrors(m, 2, 5, "adversarial", np.random.default_rng(SEED), period=4)
    e = np.stack([errs.sample(k) for k in range(8)])
    assert np.allclose(np.abs(e[2:, :, 3] - e[:-2, :, 3]), 0.2)


def test_sensor_delays_the_reading():
    s = Sensor(MeasurementModel(measurement_delay=0.2), 0.1)
    got = [s.observe(np.array([[float(k), 1.0, 0.0, 1.0]]))[0, 0] for k in range(5)]
    assert got == [0.0, 0.0, 0.0, 1.0, 2.0]


def test_propagated_box_contains_every_trajectory():
    """Order preservation: boxes advanced corner-wise contain every sampled trajectory."""
    rng = np.random.default_rng(SEED)
    dyn = ix.agents(P)
    n, steps = 400, 15
    lo = np.column_stack([rng.uniform(0, 100, n), rng.uniform(2, 29, n), rng.uniform(0, 100, n),
                          rng.uniform(2, 29, n)])
    hi = lo + rng.uniform(0, 1, (n, 4))
    hi[:, 1::2] = np.minimum(hi[:, 1::2], 30.0)
    x = lo + rng.random((n, 4)) * (hi - lo)
    u1 = rng.uniform(-1, 1, (steps, n))
    for k in range(steps):
        a2 = rng.uniform(-1.0, 1.0, n)
        lo, hi = propagate_box(lo, hi, dyn, np.column_stack([u1[k], np.full(n, -1.0)]),
                               np.column_stack([u1[k], np.full(n, 1.0)]), P.dt)
        x[:, 0], x[:, 1] = advance(dyn[0], x[:, 0], x[:, 1], u1[k], np.full(n, P.dt))
        x[:, 2], x[:, 3] = advance(dyn[1], x[:, 2], x[:, 3], a2, np.full(n, P.dt))
        assert np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9)


# --- robust supervisor: corners vs dense sampling -----------------------------------------------


def _boxes(rng, n, size):
    """Boxes near the capture-set boundary of {a,b,c} (p2 placed around the boundary section)."""
    p1 = rng.uniform(350, 480, n)
    v1 = rng.uniform(5, 25, n)
    v2 = rng.uniform(5, 25, n)
    p2 = rng.uniform(150, 480, n)
    lo = np.column_stack([p1, v1, p2, v2])
    hi = lo + size * rng.random((n, 4)) * np.array([1.0, 0.1, 1.0, 0.1])
    return lo, hi


def test_corners_equal_dense_sampling_of_the_box():
    """The robust admissible set is the intersection of the per-state sets (exact, not only sound)."""
    rng = np.random.default_rng(SEED)
    sup = ix.supervisor(P)
    rob = RobustOrderSupervisor(sup)
    g, tol, dt = sup.packed, sup.kernel_tol, sup.dt
    n, k = 120, 6
    lo, hi = _boxes(rng, n, 3.0)
    for j, est in enumerate(sup.estimates):
        idx = np.full(n, j)
        robust = rob.admissible_box(idx, lo, hi)
        a_low, a_high = sup.accel_of(est)
        checked = 0
        for i in range(n):
            grid = [np.linspace(lo[i, c], hi[i, c], k) for c in range(4)]
            pts = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1).reshape(-1, 4)
            sets = np.array([_admissible_one(g, tol, dt, a_low, a_high, *x)[:4] for x in pts], dtype=float)
            has_after, has_before = bool(robust[i, 0]), bool(robust[i, 2])
            assert has_after == bool(np.all(sets[:, 0])), i
            assert has_before == bool(np.all(sets[:, 2])), i
            if has_after:
                assert robust[i, 1] == pytest.approx(sets[:, 1].min(), abs=1e-9)
            if has_before:
                assert robust[i, 3] == pytest.approx(sets[:, 3].max(), abs=1e-9)
            checked += has_after or has_before
        assert 10 < checked < n  # both feasible and infeasible boxes were exercised


def test_point_boxes_give_the_exact_decisions():
    rng = np.random.default_rng(SEED)
    sup = ix.supervisor(P)
    rob = RobustOrderSupervisor(sup)
    lo, _ = _boxes(rng, 3000, 0.0)
    idx = rng.integers(0, 3, lo.shape[0])
    ud = rng.uniform(-1, 1, lo.shape[0])
    u0, o0 = sup.decide_batch(idx, lo, ud)
    u1, o1 = rob.decide_box(idx, lo, lo, ud)
    assert np.array_equal(u0, u1) and np.array_equal(o0, o1)
    assert 0 < o0.sum() < lo.shape[0]


# --- closed loop --------------------------------------------------------------------------------


def _episodes(n, steps, seed=SEED):
    from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes

    loop = ix.closed_loop(P)
    rng = np.random.default_rng(seed)
    batch = sample_episodes(EpisodeDistribution(), P, n, steps, rng, loop.supervisor.capture_set(ix.Q1))
    return loop, batch, desired_input(batch, P, 0.5, P.dt)


def _run(loop, batch, desired, steps):
    from hmhs.simulate import Scenario, simulate

    d = batch.w * P.d_bar

    def dist(t, x, mode):
        return d[:, round(t / P.dt)]

    sc = Scenario(initial_state=batch.initial_state, switch_times=batch.switch_times,
                  duration=steps * P.dt, desired_input=desired, disturbance=dist, seed=SEED)
    return simulate(loop, sc)


def _measured(loop, model, policy, robust=True, rule="estimator"):
    """The loop sensing through ``model`` (``TwoVehicleLoop.measurement``: the scene loop's
    SceneMeasuredController), errors of ``policy`` from seed SEED + 1."""
    setting = ErrorSetting(model, policy=policy, robust=robust, seed=SEED + 1,
                           period=2 * P.window_steps if rule == "estimator" else 2)
    ev = float(model.errors(2)[1][1]) if robust else 0.0
    if rule == "estimator":
        def inner():
            return ix.MovingAverageRule(P, loop.estimator, speed_error=ev)
    else:
        def inner():
            return ix.set_membership_rule(P, loop.estimator, speed_error=ev)
    return dataclasses.replace(loop, measurement=setting, rule_factory=inner)


def _true_mode_kept(res, loop):
    member = np.array([[q in e for q in ix.MODES] for e in loop.estimator.modes])
    return bool(np.all(member[res.estimates[:, :-1], res.modes]))


def test_zero_error_model_reproduces_todays_runs_exactly():
    loop, batch, desired = _episodes(60, 300)
    base = _run(loop, batch, desired, 300)
    noisy = _measured(loop, MeasurementModel(), None)
    res = _run(noisy, batch, desired, 300)
    assert np.array_equal(base.u_applied, res.u_applied)
    assert np.array_equal(base.estimates, res.estimates)
    assert np.array_equal(base.overridden, res.overridden)
    assert base.overrides.sum() > 0


@pytest.mark.parametrize(
    ("level", "delay", "policy", "rule"),
    [
        ((0.05, 0.01), 0.0, "adversarial", "estimator"),
        ((1.0, 0.1), 0.0, "bias", "estimator"),
        ((1.0, 0.1), 0.3, "random", "estimator"),
        ((0.5, 0.05), 0.2, "adversarial", "set-membership"),
    ],
)
def test_errors_inside_the_bounds_never_collide(level, delay, policy, rule):
    """Robust supervisor + robust estimator: 0 collisions from feasible starts, true mode kept;
    the supervisor and estimator that ignore the errors collide on the same episodes."""
    steps = 300
    loop, batch, desired = _episodes(80, steps)
    model = MeasurementModel(*level, measurement_delay=delay, actuation_delay=delay)
    robust = _measured(loop, model, policy, rule=rule)
    res = _run(robust, batch, desired, steps)
    ok = ~res.sensing["initial_infeasible"]
    assert ok.sum() >= 60
    assert not np.any(res.collision[ok]), np.flatnonzero(res.collision & ok)
    assert _true_mode_kept(res, loop)
    naive = _measured(loop, model, policy, robust=False, rule=rule)
    bad = _run(naive, batch, desired, steps)
    assert bad.collision[ok].sum() > 0


def test_robust_thresholds_keep_a_coasting_driver_in_c():
    """The issue's case: c at the bottom of its band (d = −d̄) reads as braking under speed noise."""
    n, steps = 40, 200
    ev = 0.01
    v = 20.0 - P.d_bar * P.dt * np.arange(steps + 1)  # mode c, d = −d̄ all the time
    for policy in ("random", "adversarial"):
        errs = SensorErrors(MeasurementModel(0.0, ev), 2, n, policy, np.random.default_rng(SEED),
                            period=2 * P.window_steps)
        readings = [v[k] + errs.sample(k)[:, 3] for k in range(steps + 1)]
        for speed_error, should_keep in ((ev, True), (0.0, False)):
            rule = ix.MovingAverageRule(P, speed_error=speed_error)
            rule.reset(n)
            fired = np.zeros(n, dtype=bool)
            for y in readings:
                fired |= rule.events(y) == rule.y_b
            assert (not fired.any()) if should_keep else fired.any(), (policy, speed_error)


def test_robust_rule_still_detects_braking():
    """Braking at β = −0.8 is still isolated with ē_v = 0.1 m/s (threshold −d̄ − 2 ē_v / T = −0.6);
    at exactly β_b = −0.6 it no longer is: the price of the error bound."""
    for rate, isolated in ((0.8, True), (0.6, False)):
        rule = ix.MovingAverageRule(P, speed_error=0.1)
        rule.reset(1)
        v = 25.0 - rate * P.dt * np.arange(60)
        events = [int(rule.events(np.array([x + 0.1 * (-1) ** k]))[0]) for k, x in enumerate(v)]
        assert (rule.y_b in events) == isolated


def test_speed_error_is_validated():
    with pytest.raises(EstimatorError, match="^speed_error: must be finite and >= 0"):
        ix.MovingAverageRule(P, speed_error=-1.0)
    with pytest.raises(EstimatorError, match="^speed_error: must be finite and >= 0"):
        ix.set_membership_rule(P, speed_error=float("inf"))


def test_error_setting_validates():
    from hmhs.measurement import ErrorSetting

    with pytest.raises(ModelError, match="^error_policy: must be one of"):
        ErrorSetting(MeasurementModel(), policy="gaussian")
    with pytest.raises(ModelError, match="^envelope.high: must be > envelope.low"):
        ErrorSetting(MeasurementModel(), envelope=(1.0, -1.0))


def test_falsification_with_errors_inside_the_bounds():
    """Reduced falsifier (corners + Sobol): robust 0 collisions; ignoring the errors collides."""
    from hmhs.campaign.falsify import FalsificationSpec, falsify
    from hmhs.measurement import ErrorSetting

    model = MeasurementModel(0.25, 0.05, 0.1, 0.1)
    found = {}
    for robust in (True, False):
        setting = ErrorSetting(model, policy="bias", robust=robust, seed=SEED)
        spec = FalsificationSpec(params=PAPER, supervisor="estimator", corners=64, sobol=64, de_maxiter=0,
                                 seed=SEED, horizon=25.0, margin_range=(1e-3, 2.0), measurement=setting)
        res = falsify(spec)
        found[robust] = res.collisions
        assert res.to_dict()["measurement"]["robust"] is robust
    assert found[True] == 0 and found[False] > 0, found


def test_committed_start_under_actuation_delay_is_not_feasible():
    """Found by the falsifier: vehicle 2 still in its zone, vehicle 1 0.17 s from its zone at full
    speed, 0.3 s of committed input. The first decision acts at 0.3 s, too late; such a start
    must be flagged (not counted as a safe start), and no flagged-feasible start collides."""
    from hmhs.simulate import Scenario, simulate

    loop = ix.closed_loop(P)
    model = MeasurementModel(0.0, 0.0, 0.0, 0.3)
    run = dataclasses.replace(loop, measurement=ErrorSetting(model, policy=None))
    x0 = np.array([[495.0, 30.0, 544.99974749, 30.0], [300.0, 10.0, 100.0, 10.0]])
    res = simulate(run, Scenario(initial_state=x0, duration=5.0, desired_input=1.0, disturbance=0.0))
    assert res.collision.tolist() == [True, False]
    assert res.sensing["initial_infeasible"].tolist() == [True, False]
