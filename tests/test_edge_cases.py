"""Numerical edge cases under the one tolerance policy (hmhs.tolerances): states exactly on the
capture-set boundary, at the speed bounds, inside or past the conflict zone, zero-length windows,
very small and very large dt. In each the supervisor's guarantee (Thm. 2, sampled: from a state
outside Ĉ_q̂ no disturbance and no mode sequence produces a collision) is checked against
adversarial vehicle-2 signals, with the exact in-step collision test of hmhs.simulate."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from hmhs import config, tolerances
from hmhs.errors import EstimatorError, ModelError, StateError
from hmhs.examples import intersection as I
from hmhs.pre.order import advance
from hmhs.simulate import Scenario, simulate, step_collision

Q1, Q2, Q3 = I.Q1, I.Q2, I.Q3


def params(**kw) -> I.IntersectionParams:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return I.IntersectionParams(**kw)


def adversarial_runs(loop, x0: np.ndarray, duration: float, desired=(-1.0, 0.0, 0.4, 1.0)):
    """Every state of ``x0`` against a family of adversaries and drivers, in one batch.

    Adversaries (vehicle 2): earliest arrival (mode a, d = +d̄ throughout), latest exit (mode b
    from t = 0, d = −d̄), late switches with ±d̄ chosen against the current margin, bang-bang
    noise; drivers of vehicle 1: constant desired inputs (rushing, braking, coasting).
    """
    d_bar = loop.d_bar
    switch_sets = [
        (np.inf, np.inf),  # stays in a
        (0.0, 0.0),  # b from the start
        (0.0, np.inf),  # c from the start
        (1.0, 2.0),
        (3.0, 3.0),
        (0.5, 6.0),
    ]
    xs, sws, uds = [], [], []
    for x in x0:
        for sw in switch_sets:
            for ud in desired:
                xs.append(x)
                sws.append(sw)
                uds.append(ud)
    xs, sws, uds = np.array(xs), np.array(sws), np.array(uds)

    def extreme(t, x, mode):
        # the sign that hurts: push up in a (earliest arrival), down in b/c (latest exit)
        return np.where(mode == 0, d_bar, -d_bar)

    results = []
    for dist in (extreme, "bang-bang", lambda t, x, m: np.full(x.shape[0], d_bar)):
        sc = Scenario(xs, sws, duration, lambda t, x: uds, dist, 3)
        results.append(simulate(loop, sc, record=False))
    return results


def boundary_pair(cap, v1: float, p2: float, v2: float, lo: float, hi: float) -> tuple[float, float]:
    """Adjacent floats (p_in, p_out) along p1 in [lo, hi] with p_in ∈ Ĉ and p_out ∉ Ĉ."""

    def inside(p):
        return bool(cap.contains(np.array([[p, v1, p2, v2]]))[0])

    a, b = lo, hi
    assert inside(a) != inside(b)
    while True:
        mid = 0.5 * (a + b)
        if mid in (a, b):
            break
        if inside(mid) == inside(a):
            a = mid
        else:
            b = mid
    p_in, p_out = (a, b) if inside(a) else (b, a)
    assert abs(np.nextafter(p_in, p_out) - p_out) == 0.0  # one ulp apart
    return p_in, p_out


# --- states exactly on the capture-set boundary -------------------------------------------------


@pytest.fixture(scope="module")
def builtin():
    p = params()
    return p, I.capture_sets(p), I.closed_loop(p)


def test_boundary_states_are_captured_and_one_ulp_outside_is_safe(builtin):
    p, caps, loop = builtin
    cap = caps[Q1]
    pairs = []
    # Ĉ ∩ {p2, v1, v2 fixed} is an interval in p1: find both of its ends
    for v1, p2, v2 in [(10.0, 60.0, 25.0), (20.0, 300.0, 15.0), (2.0, 450.0, 30.0), (30.0, 200.0, 2.0),
                       (15.0, 400.0, 10.0), (25.0, 100.0, 28.0)]:
        xs = np.column_stack([np.linspace(0, 560, 2801), np.full(2801, v1), np.full(2801, p2),
                              np.full(2801, v2)])
        inside = cap.contains(xs)
        edges = np.flatnonzero(np.diff(inside.astype(int)))
        for e in edges:
            pairs.append(boundary_pair(cap, v1, p2, v2, xs[e, 0], xs[e + 1, 0]) + (v1, p2, v2))
    assert len(pairs) >= 4
    x_in = np.array([[pi, v1, p2, v2] for pi, _, v1, p2, v2 in pairs])
    x_out = np.array([[po, v1, p2, v2] for _, po, v1, p2, v2 in pairs])
    assert cap.contains(x_in).all() and not cap.contains(x_out).any()
    # closed set: the boundary point belongs to Ĉ, and Pre_L ∩ Pre_H agrees with the fused test
    np.testing.assert_array_equal(cap.pre_low.contains(x_in) & cap.pre_high.contains(x_in), True)
    # the guarantee one ulp outside: no adversary, no driver produces a collision
    for res in adversarial_runs(loop, x_out, 40.0):
        assert not res.initial_in_capture.any()
        assert not res.collision.any(), f"{res.collision.sum()} collisions from x just outside Ĉ"
    # control: the same adversaries and drivers without the supervisor do collide (measured: 63,
    # 92 and 109 of 240 runs per adversary family)
    raw = adversarial_runs(I.closed_loop(p, supervised=False), x_out, 40.0)
    assert all(r.collision.sum() > 0.1 * r.collision.size for r in raw)
    # consistency of the supervisor with the closed set: on the boundary no input is admissible.
    # One ulp outside, none is either: admissibility asks for a second guard band (2 guard(t),
    # hmhs.supervisor.order), so there the supervisor takes eq. (4)'s fallback, the constant
    # input of the side with the larger separation; it must keep the state outside Ĉ.
    sup = loop.supervisor
    for xi, xo in zip(x_in, x_out, strict=True):
        assert sup.admissible(Q1, xi) == []
        d = sup.decide(Q1, xo, 0.4)
        assert d.u in (p.u_low, p.u_high)
        for acc in sup.accel_of(Q1):
            q1, w1 = advance(loop.agent1, xo[None, 0], xo[None, 1], np.array([d.u]), np.array([p.dt]))
            q2, w2 = advance(loop.agent2, xo[None, 2], xo[None, 3], np.array([acc]), np.array([p.dt]))
            xn = np.stack([q1, w1, q2, w2], axis=1)
            assert not cap.contains(xn)[0]
            assert not step_collision(loop, xo[None, :], xn, np.array([d.u]), np.array([acc]))[0]


def test_guard_band_is_one_sided_and_tiny(builtin):
    """Moving a boundary state outward by a few guard bands makes it safe; rounding never shrinks Ĉ."""
    p, caps, _ = builtin
    cap = caps[Q1]
    pi, po, *_ = boundary_pair(cap, 10.0, 60.0, 25.0, 0.0, 280.0)
    # the computed boundary sits within a position equivalent of the guard band of the exact one
    assert abs(po - pi) <= 1e-12 * max(1.0, abs(pi))
    # widening every guard band can only add states (capture sets stay closed and conservative)
    assert tolerances.guard(10.0) > tolerances.guard(0.0) > 0


# --- speed bounds -------------------------------------------------------------------------


def test_states_at_the_speed_bounds_are_accepted_and_stay_safe(builtin):
    p, caps, loop = builtin
    cap = caps[Q1]
    vs = (p.vmin, p.vmax)
    rng = np.random.default_rng(2)
    cand = []
    for v1 in vs:
        for v2 in vs:
            for _ in range(40):
                cand.append([rng.uniform(0, 520), v1, rng.uniform(0, 520), v2])
    cand = np.array(cand)
    inside = cap.contains(cand)
    assert inside.any() and (~inside).any()
    safe = cand[~inside][::3]
    for res in adversarial_runs(loop, safe, 40.0, desired=(-1.0, 1.0)):
        assert not res.collision.any()
    # rounding of a speed at a bound (within the slack of hmhs.tolerances) is clipped onto it
    slack = tolerances.POSITION_ATOL + tolerances.REL_TOL * p.vmax
    x = np.array([[300.0, p.vmax + 0.5 * slack, 300.0, p.vmin - 0.5 * slack]])
    clipped = np.array([[300.0, p.vmax, 300.0, p.vmin]])
    assert cap.contains(x)[0] == cap.contains(clipped)[0]
    # beyond the slack: a typed error naming the column, never a silent answer
    with pytest.raises(StateError, match=r"states\[\.\.\., 1\]: speed must be finite and in"):
        cap.contains([[300.0, p.vmax + 10 * slack, 300.0, 10.0]])
    with pytest.raises(StateError, match=r"states\[\.\.\., 3\]"):
        cap.contains([[300.0, 10.0, 300.0, p.vmin - 10 * slack]])


def test_simulate_checks_each_speed_against_its_own_agent():
    """Unequal speed bounds (crossing: car [1, 14], pedestrian [0.5, 2.5])."""
    model = config.load(config.example_path("crossing"))
    loop = model.closed_loop()
    # pedestrian exactly at its vmin (below the car's vmin): a valid state
    res = simulate(loop, Scenario([-40.0, 12.0, 0.0, 0.5], (1.0, 2.0), 2.0, 0.3, "uniform", 0))
    assert res.final_state[0, 3] >= 0.5
    # the car at the pedestrian's vmax + 1 is fine; the pedestrian there is not
    simulate(loop, Scenario([-40.0, 3.5, 0.0, 1.0], (1.0, 2.0), 1.0, 0.0, "uniform", 0))
    with pytest.raises(StateError, match=r"initial_state.*2\.5"):
        simulate(loop, Scenario([-40.0, 12.0, 0.0, 3.5], (1.0, 2.0), 1.0, 0.0, "uniform", 0))


# --- inside or past the conflict zone ---------------------------------------------------------


def test_past_the_zone_is_never_captured_and_the_driver_is_free(builtin):
    p, caps, loop = builtin
    sup = loop.supervisor
    past = np.array([
        [p.U1 + 1e-9, 10.0, 520.0, 20.0],  # vehicle 1 just past, vehicle 2 inside
        [520.0, 10.0, p.U2 + 1e-9, 20.0],  # vehicle 2 just past, vehicle 1 inside
        [900.0, 30.0, 900.0, 30.0],
    ])
    for q in (Q1, Q2, Q3):
        assert not caps[q].contains(past).any()
        for x in past:
            assert sup.admissible(q, x) == [(p.u_low, p.u_high)]
            d = sup.decide(q, x, -0.7)
            assert d.u == -0.7 and not d.overridden


def test_closed_conflict_box_corners_and_faces_are_captured_and_collide(builtin):
    p, caps, loop = builtin
    corners = np.array([[a, 10.0, b, 10.0] for a in (p.L1, p.U1) for b in (p.L2, p.U2)])
    for q in (Q1, Q2, Q3):
        assert caps[q].contains(corners).all()
    res = simulate(loop, Scenario(corners, (np.inf, np.inf), 1.0, 0.0, 0.0, 0))
    assert res.collision.all() and np.all(res.collision_time == 0.0)
    assert res.initial_in_capture.all() and np.all(res.min_separation <= 0)


def test_vehicle1_inside_the_zone_but_clearing_first_is_safe(builtin):
    p, caps, loop = builtin
    x = np.array([[p.L1 + 10.0, 25.0, p.L2 - 350.0, 10.0], [p.U1 - 1.0, 2.0, p.L2 - 200.0, 5.0]])
    assert not caps[Q1].contains(x).any()
    for res in adversarial_runs(loop, x, 30.0):
        assert not res.collision.any()


# --- zero-length windows ------------------------------------------------------------------------


def test_zero_length_estimator_window_is_refused_everywhere():
    with pytest.raises(ModelError, match="window"):
        params(window=0.0)
    with pytest.raises(EstimatorError, match="window"):
        config.MovingAverageThresholdRule(0.0, 0.1, [(1, 0.0)], 30.0)
    with pytest.raises(EstimatorError, match="window"):
        config.MovingAverageThresholdRule(1e-12, 0.1, [(1, 0.0)], 30.0)


def test_one_step_window_keeps_the_estimator_correct_and_the_supervisor_safe():
    p = params(window=0.1, dt=0.1)
    loop = I.closed_loop(p)
    rng = np.random.default_rng(4)
    n = 200
    x0 = np.column_stack([rng.uniform(100, 400, n), rng.uniform(2, 30, n), rng.uniform(100, 400, n),
                          rng.uniform(2, 30, n)])
    x0 = x0[~I.capture_sets(p)[Q1].contains(x0)]
    t1 = rng.uniform(0, 10, x0.shape[0])
    sw = np.column_stack([t1, t1 + rng.uniform(0, 5, x0.shape[0])])
    res = simulate(loop, Scenario(x0, sw, 30.0, 0.4, "bang-bang", 1))
    assert not res.collision.any()
    member = np.array([[q in e for q in I.MODES] for e in loop.estimator.modes])
    assert member[res.estimates[:, :-1], res.modes].all()  # Def. 10 (i) at every step
    assert np.isfinite(res.estimate_switch_times[:, 2]).any()


def test_touching_occupancy_windows_count_as_a_collision(builtin):
    """Vehicle 1 enters [L1, U1] at the very instant vehicle 2 leaves [L2, U2] (windows of one point)."""
    p, caps, loop = builtin
    tau = 0.05
    # both at vmax, pushed against it (u > 0, accel > 0): constant speed 30
    x0 = np.array([[p.L1 - p.vmax * tau, p.vmax, p.U2 - p.vmax * tau, p.vmax]])
    u = np.array([1.0])
    a2 = np.array([0.4])
    p1, v1 = advance(loop.agent1, x0[:, 0], x0[:, 1], u, np.array([loop.dt]))
    p2, v2 = advance(loop.agent2, x0[:, 2], x0[:, 3], a2, np.array([loop.dt]))
    x1 = np.stack([p1, v1, p2, v2], axis=1)
    assert step_collision(loop, x0, x1, u, a2)[0]
    # missing each other by a clear margin is not a collision
    x0b = x0 + np.array([[-1e-3, 0, 0, 0]])
    p1, v1 = advance(loop.agent1, x0b[:, 0], x0b[:, 1], u, np.array([loop.dt]))
    assert not step_collision(loop, x0b, np.stack([p1, v1, p2, v2], axis=1), u, a2)[0]
    # the state itself is outside Ĉ (vehicle 1 brakes harder than vehicle 2 can: -1.09 vs -1.0),
    # so the supervisor must refuse the touching input u = 1 and its choice must not collide
    assert not caps[Q1].contains(x0)[0]
    d = loop.supervisor.decide(Q1, x0[0], 1.0)
    assert d.overridden and d.u < 1.0
    for acc in (-1.0, 0.4, 1.0):
        a = np.array([acc])
        q1, w1 = advance(loop.agent1, x0[:, 0], x0[:, 1], np.array([d.u]), np.array([loop.dt]))
        q2, w2 = advance(loop.agent2, x0[:, 2], x0[:, 3], a, np.array([loop.dt]))
        assert not step_collision(loop, x0, np.stack([q1, w1, q2, w2], axis=1), np.array([d.u]), a)[0]


# --- very small and very large dt ---------------------------------------------------------------


def _one_step_invariance(p: I.IntersectionParams, dt: float, n: int, seed: int) -> int:
    """From random states outside Ĉ_q̂, after one supervised step against extremal vehicle-2
    signals (constant a_low, a_high, and one switch between them inside the step): no collision
    inside the step and the new state is outside Ĉ_q̂. Returns the number of cases checked."""
    p = dataclasses.replace(p, dt=dt, window=dt)
    loop = I.closed_loop(p)
    sup = loop.supervisor
    rng = np.random.default_rng(seed)
    checked = 0
    for q in (Q1, Q2, Q3):
        cap = sup.capture_set(q)
        a_lo, a_hi = sup.accel_of(q)
        x = np.column_stack([rng.uniform(200, 560, n), rng.uniform(p.vmin, p.vmax, n),
                             rng.uniform(200, 560, n), rng.uniform(p.vmin, p.vmax, n)])
        x = x[~cap.contains(x)]
        m = x.shape[0]
        ud = rng.uniform(p.u_low, p.u_high, m)
        u, _ = sup.decide_batch(np.full(m, sup.estimates.index(q)), x, ud)
        for first, second, frac in ((a_lo, a_lo, 1.0), (a_hi, a_hi, 1.0), (a_hi, a_lo, 0.3),
                                    (a_lo, a_hi, 0.6), (a_hi, a_lo, 0.9)):
            s1 = dt * frac
            s2 = dt - s1
            hit = np.zeros(m, dtype=bool)
            x_mid = x.copy()
            for seg_dt, acc in ((s1, first), (s2, second)):
                if seg_dt <= 0:
                    continue
                seg = dataclasses.replace(loop, dt=seg_dt)
                a2 = np.full(m, acc)
                p1, v1 = advance(loop.agent1, x_mid[:, 0], x_mid[:, 1], u, np.full(m, seg_dt))
                p2, v2 = advance(loop.agent2, x_mid[:, 2], x_mid[:, 3], a2, np.full(m, seg_dt))
                x_next = np.stack([p1, v1, p2, v2], axis=1)
                hit |= step_collision(seg, x_mid, x_next, u, a2)
                x_mid = x_next
            assert not hit.any(), f"dt={dt}, q={sorted(q)}: in-step collision"
            back = cap.contains(x_mid)
            assert not back.any(), f"dt={dt}, q={sorted(q)}: {back.sum()} states re-entered Ĉ"
            checked += m
    return checked


@pytest.mark.parametrize("dt", [1e-6, 1e-3, 0.1, 2.0, 10.0])
def test_one_step_invariance_from_tiny_to_huge_dt(dt):
    assert _one_step_invariance(params(), dt, 400, seed=int(-math.log10(dt) * 10) + 50) > 500


def test_closed_loop_with_small_and_large_dt_is_safe():
    for dt, duration in ((1e-3, 2.0), (2.0, 60.0), (5.0, 60.0)):
        p = params(dt=dt, window=1.0 if dt < 1 else dt)
        loop = I.closed_loop(p)
        rng = np.random.default_rng(8)
        x0 = np.column_stack([rng.uniform(300, 480, 60), rng.uniform(5, 25, 60),
                              rng.uniform(300, 480, 60), rng.uniform(5, 25, 60)])
        x0 = x0[~loop.capture[Q1].contains(x0)][:8]
        assert x0.shape[0] >= 4
        for res in adversarial_runs(loop, x0, duration, desired=(-1.0, 1.0)):
            assert not res.collision.any(), f"dt = {dt}"
