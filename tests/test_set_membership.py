"""Set-membership rule (Def. 7 information state): correctness (Def. 10 (i)), exactness, speed.

Correctness is checked against an independent fine-grained simulation of vehicle 2: mode
switches at sub-step instants that are not sampling instants (so inside a step, a -> c -> b
within one step included), the disturbance piecewise constant on the sub-steps, speeds driven into
both saturations. The estimate held over [t_k, t_k+1) must contain every mode active then.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hmhs.errors import EstimatorError, StateError
from hmhs.estimator import OnlineEstimate
from hmhs.examples import intersection as ix
from hmhs.kinematics import advance
from hmhs.set_membership import SetMembershipRule

P = ix.IntersectionParams()


def speed_bounds(v0, start, end, params=P):
    return ix.set_membership_rule(params).speed_bounds(v0, MODES.index(start), MODES.index(end))


MODES = ix.MODES  # ("a", "c", "b")
BETA = np.array([P.beta[q] for q in MODES])
EST = ix.estimator(P)
SUB = 7  # sub-steps per sampling period: switch instants fall inside steps


def fine_runs(rng, n, steps, profile, scale=1.0):
    """Vehicle-2 speeds at the samples and the set of modes active in each step (bitmask)."""
    _, agent2 = ix.agents(P)
    h = P.dt / SUB
    total = steps * SUB
    # switch sub-step indices: anywhere on the fine grid, several per step possible
    k_ac = rng.integers(0, total, n)
    k_cb = k_ac + rng.integers(0, total // 2, n)
    never = rng.random(n) < 0.15
    k_ac[never] = total + 1
    k_cb[never | (rng.random(n) < 0.15)] = total + 1
    v = np.empty((n, steps + 1))
    v[:, 0] = np.where(rng.random(n) < 0.3, P.vmax, np.where(rng.random(n) < 0.3, P.vmin,
                                                             rng.uniform(P.vmin, P.vmax, n)))
    active = np.zeros((n, steps), dtype=np.int64)
    speed = v[:, 0].copy()
    for j in range(total):
        mode = (j >= k_ac).astype(int) + (j >= k_cb).astype(int)
        active[:, j // SUB] |= 1 << mode
        if profile == "uniform":
            w = rng.uniform(-1, 1, n)
        elif profile == "bang-bang":
            w = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        else:  # extremes that hug each mode's bounds: the tightest case for the rule
            w = np.where((j // SUB) % 2 == 0, -1.0, 1.0) * np.ones(n)
        accel = BETA[mode] + scale * P.d_bar * w
        _, speed = advance(agent2, np.zeros(n), speed, accel, np.full(n, h))
        if (j + 1) % SUB == 0:
            v[:, (j + 1) // SUB] = speed
    return v, active


def run_rule(rule, v):
    online = OnlineEstimate(EST, rule, batch=v.shape[0])
    est = np.empty((v.shape[0], v.shape[1]), dtype=np.int64)
    for k in range(v.shape[1]):
        est[:, k] = online.update(v[:, k])
    return est


def masks():
    return np.array([sum(1 << MODES.index(q) for q in e) for e in EST.modes])


@pytest.mark.parametrize("profile", ["uniform", "bang-bang", "extreme"])
def test_true_mode_always_in_estimate_with_switches_inside_steps(profile):
    rng = np.random.default_rng({"uniform": 1, "bang-bang": 2, "extreme": 3}[profile])
    v, active = fine_runs(rng, 2000, 120, profile)
    rule = ix.set_membership_rule(P, EST)
    est = run_rule(rule, v)
    m = masks()[est[:, :-1]]
    lost = (active & ~m) != 0
    assert not lost.any(), f"true mode ruled out in {int(lost.sum())} steps"
    assert not rule.inconsistent.any()
    # the runs do exercise the rule: estimates shrink, and saturated speeds occur
    assert (est[:, -1] == EST.index(ix.Q3)).mean() > 0.3
    assert np.isclose(v, P.vmax).any() and np.isclose(v, P.vmin).any()


def test_never_keeps_a_mode_the_moving_average_ruled_out():
    rng = np.random.default_rng(7)
    v, active = fine_runs(rng, 2000, 200, "uniform")
    sm = run_rule(ix.set_membership_rule(P, EST), v)
    ma = run_rule(ix.MovingAverageRule(P, EST), v)
    m = masks()
    assert np.all((m[sm] & ~m[ma]) == 0), "set-membership estimate must be within the moving average's"
    # and strictly earlier on average: time at which a is ruled out
    first_sm = np.argmax(sm != 0, axis=1)[(sm != 0).any(axis=1)]
    first_ma = np.argmax(ma != 0, axis=1)[(ma != 0).any(axis=1)]
    assert first_sm.mean() < first_ma.mean()


def test_enlarged_disturbance_is_flagged_inconsistent_or_loses_the_mode():
    rng = np.random.default_rng(11)
    v, active = fine_runs(rng, 500, 100, "bang-bang", scale=1.6)
    rule = ix.set_membership_rule(P, EST)
    est = run_rule(rule, v)
    lost = ((active & ~masks()[est[:, :-1]]) != 0).any(axis=1)
    # most violations are detected (no run of H fits the data); some are not detectable (an
    # a-run with d < -d̄ looks like c) and make the estimate lose the true mode: the reason the
    # enlarged-disturbance negative control of the campaigns can find collisions
    assert rule.inconsistent.mean() > 0.5
    assert lost.any()


@given(
    v0=st.floats(P.vmin, P.vmax),
    start=st.sampled_from(MODES),
    seed=st.integers(0, 2**31 - 1),
)
def test_speed_bounds_contain_every_reachable_speed_and_are_attained(v0, start, seed):
    rng = np.random.default_rng(seed)
    _, agent2 = ix.agents(P)
    i0 = MODES.index(start)
    for end in MODES[i0:]:
        lo, hi = speed_bounds(np.array([v0]), start, end, P)
        i1 = MODES.index(end)
        # random paths start -> end with switches inside the step and random disturbances
        n, sub = 300, 20
        h = P.dt / sub
        cut1 = rng.integers(0, sub + 1, n)
        cut2 = np.minimum(cut1 + rng.integers(0, sub + 1, n), sub)
        speed = np.full(n, v0)
        for j in range(sub):
            mode = np.where(j < cut1, i0, np.where(j < cut2, min(i0 + 1, i1), i1))
            accel = BETA[mode] + P.d_bar * rng.choice([-1.0, 1.0, 0.3], n)
            _, speed = advance(agent2, np.zeros(n), speed, accel, np.full(n, h))
        assert np.all(speed >= lo[0] - 1e-9) and np.all(speed <= hi[0] + 1e-9)
        # the bounds are attained by the constant extreme signals (exactness)
        _, v_lo = advance(agent2, 0.0, v0, BETA[i1] - P.d_bar, P.dt)
        _, v_hi = advance(agent2, 0.0, v0, BETA[i0] + P.d_bar, P.dt)
        assert v_lo == lo[0] and v_hi == hi[0]


def test_thresholds_are_exact_up_to_the_guard_band():
    rule = ix.set_membership_rule(P, EST)
    v0 = np.array([10.0, 10.0, 10.0, 10.0, P.vmax, P.vmin, P.vmin])
    lo_a = speed_bounds(v0, "a", "a", P)[0]
    lo_c = speed_bounds(v0, "c", "c", P)[0]
    v1 = np.array([
        lo_a[0],  # a's bound attained: a kept
        lo_a[1] - 1e-6,  # just below: a ruled out
        lo_c[2],  # c's bound attained: c kept
        lo_c[3] - 1e-6,  # just below: only b remains
        P.vmax,  # a saturated at vmax: a kept
        P.vmin,  # at vmin: a (acceleration >= 0.2) cannot stay, c can
        P.vmin + 0.5 * (P.beta_a - P.d_bar) * P.dt,  # a would reach at least vmin + 0.02
    ])
    rule.reset(7)
    assert rule.events(v0).tolist() == [0] * 7
    ev = rule.events(v1)
    y_cb, y_b = EST.event_index(ix.Y_CB), EST.event_index(ix.Y_B)
    assert ev.tolist() == [0, y_cb, y_cb, y_b, 0, y_cb, y_cb]
    assert not rule.inconsistent.any()
    # next step: speeds held, except a gain of 1 m/s in the last episode. Held speeds fit the
    # first remaining mode (a or c) everywhere but in episode 3, where only b is left and b must
    # slow down away from vmin; the 1 m/s gain exceeds even a's bound V(v0, βa + d̄)
    rule.events(v1 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    assert rule.inconsistent.tolist() == [False, False, False, True, False, False, True]


def test_single_step_rules_out_a_that_the_moving_average_keeps():
    """Mode c with d = +0.1: 0.01 m/s per step, below a's 0.02 but a positive average."""
    steps = 30
    v = 10.0 + 0.01 * np.arange(steps + 1)[None, :]
    sm = run_rule(ix.set_membership_rule(P, EST), v)
    ma = run_rule(ix.MovingAverageRule(P, EST), v)
    assert sm[0, 1] == EST.index(ix.Q2)
    assert np.all(ma[0] == EST.index(ix.Q1))


def test_bad_input_is_refused():
    rule = ix.set_membership_rule(P)
    with pytest.raises(EstimatorError):
        rule.reset(0)
    rule.reset(3)
    with pytest.raises(StateError):
        rule.events(np.zeros(2))
    with pytest.raises(StateError):
        rule.events(np.array([1.0, np.nan, 2.0]))
    with pytest.raises(StateError):
        rule.events(np.zeros((3, 2, 4)))
    with pytest.raises(EstimatorError):
        rule.speed_bounds(np.array([5.0]), 2, 0)
    with pytest.raises(EstimatorError):
        rule.speed_bounds(np.array([5.0]), 3, 0)
    _, agent2 = ix.agents(P)
    with pytest.raises(EstimatorError, match="dt"):
        SetMembershipRule(agent2, [0.6, 0.0, -0.6], 0.4, 0.0, [1, 2])
    with pytest.raises(EstimatorError, match="betas"):
        SetMembershipRule(agent2, [0.6, 0.6, -0.6], 0.4, 0.1, [1, 2])
    with pytest.raises(EstimatorError, match="events"):
        SetMembershipRule(agent2, [0.6, 0.0, -0.6], 0.4, 0.1, [1])


def test_four_mode_chain_never_rules_out_the_true_mode():
    """The generic chain rule (m = 4) against an independent sub-step simulation."""
    _, agent = ix.agents(P)
    betas = np.array([0.9, 0.3, -0.2, -0.8])
    d_bar, m, n, steps = 0.25, 4, 1000, 80
    rule = SetMembershipRule(agent, betas, d_bar, P.dt, [1, 2, 3])
    rng = np.random.default_rng(5)
    h = P.dt / SUB
    cuts = np.sort(rng.integers(0, steps * SUB, (n, m - 1)), axis=1)
    speed = rng.uniform(P.vmin, P.vmax, n)
    rule.reset(n)
    rule.events(speed)
    for k in range(steps):
        for j in range(SUB):
            mode = np.sum(k * SUB + j >= cuts, axis=1)
            w = np.where(rng.random(n) < 0.5, -1.0, 1.0)
            _, speed = advance(agent, np.zeros(n), speed, betas[mode] + d_bar * w, np.full(n, h))
        rule.events(speed)
        # the mode of the last sub-step is still in the information state {q_i, ..., q_{m-1}}
        assert np.all(mode >= rule.info_state)
    assert not rule.inconsistent.any()
    assert (rule.info_state == m - 1).mean() > 0.2
