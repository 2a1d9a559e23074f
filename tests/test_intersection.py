"""The intersection application (Sec. IV-B, VIII): parameters, model, estimator, capture sets."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from hmhs import tolerances
from hmhs.errors import EstimatorError, ModelError, StateError
from hmhs.estimator import Estimator
from hmhs.examples import intersection as I
from hmhs.simulate import Scenario, simulate

# --- parameters -----------------------------------------------------------------------------


def test_defaults_are_the_papers_values():
    p = I.IntersectionParams()
    assert (p.L1, p.U1, p.L2, p.U2) == (500, 550, 500, 550)
    assert (p.u_low, p.u_high, p.d_bar) == (-1, 1, 0.4)
    assert (p.beta_a, p.beta_c, p.beta_b) == (0.6, 0, -0.6)
    assert p.window_steps == 10
    # the paper's standing assumption d̄ < |βq| < 2 d̄ holds for the defaults
    for beta in (p.beta_a, p.beta_b):
        assert p.d_bar < abs(beta) < 2 * p.d_bar


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"L1": 560.0}, "U1"),
        ({"U2": 400.0}, "U2"),
        ({"u_low": 1.0}, "u_high"),
        ({"vmin": 30.0}, "vmax"),
        ({"vmin": 0.0}, "vmin"),
        ({"vmin": -1.0}, "vmin"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.1}, "dt"),
        ({"window": 0.15}, "window"),
        ({"window": 0.0}, "window"),
        ({"window": 0.04}, "window"),
        ({"k2": float("nan")}, "k2"),
        ({"vmax": float("inf")}, "vmax"),
        ({"k1": 0.0}, "k1"),
        ({"k2": -1e-3}, "k2"),
        ({"d_bar": 0.0}, "d_bar"),
        ({"beta_a": 0.3}, "beta_a"),  # mode a could decelerate: the rule would be wrong
        ({"beta_c": -0.1}, "beta_c"),  # mode c could look like b
        ({"beta_b": 0.1, "beta_c": 0.05}, "beta_c"),
    ],
)
def test_bad_params_raise_model_error_naming_the_field(overrides, field):
    with pytest.raises(ModelError) as info:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            I.IntersectionParams(**overrides)
    msg = str(info.value)
    assert msg.startswith(f"{field}:")
    assert "\n" not in msg


def test_window_multiple_of_dt_accepts_rounding():
    p = I.IntersectionParams(dt=0.05, window=0.6)
    assert p.window_steps == 12
    assert I.IntersectionParams(dt=1.0, window=3.0).window_steps == 3


@pytest.mark.parametrize("overrides", [{"beta_b": -0.3}, {"beta_a": 0.9}, {"beta_a": 0.4}])
def test_outside_paper_assumption_warns(overrides):
    with pytest.warns(UserWarning, match="paper assumes"):
        I.IntersectionParams(**overrides)


def test_with_overrides_rejects_unknown_fields():
    with pytest.raises(ModelError, match="^speed:"):
        I.IntersectionParams().with_overrides(speed=3.0)
    assert I.IntersectionParams().with_overrides(k2=0.0).k2 == 0.0


# --- model ----------------------------------------------------------------------------------


def test_system_structure_and_reach():
    h = I.system()
    assert h.modes == ("a", "c", "b")
    assert h.reach({"a"}) == {"a", "b", "c"}
    assert h.reach({"c"}) == {"c", "b"}
    assert h.reach({"b"}) == {"b"}
    assert h.initial_modes == {"a", "b", "c"}
    bad = h.unsafe.contains(np.array([[500.0, 3.0, 550.0, 29.0], [499.0, 3.0, 520.0, 9.0]]))
    assert bad.tolist() == [True, False]


def test_vector_field_saturation_eq_1_2():
    p = I.IntersectionParams()
    h = I.system(p)
    x = np.array(
        [
            [0.0, 10.0, 0.0, 10.0],  # interior
            [0.0, p.vmax, 0.0, p.vmax],  # both at vmax
            [0.0, p.vmin, 0.0, p.vmin],  # both at vmin
        ]
    )
    u = np.array([[1.0], [1.0], [-1.0]])
    d = np.array([[0.1], [0.4], [-0.4]])
    fa = h.vector_field("a", x, u, d)
    fb = h.vector_field("b", x, u, d)
    assert fa[0].tolist() == pytest.approx([10.0, 1.0 - p.k2 * 100.0, 10.0, 0.6 + 0.1])
    assert fb[0, 3] == pytest.approx(-0.6 + 0.1)
    # at vmax pushing outward: v̇ = 0 (vehicle 1 with u = 1, vehicle 2 in mode a)
    assert fa[1, 1] == 0.0 and fa[1, 3] == 0.0
    # at vmax mode b brakes
    assert fb[1, 3] == pytest.approx(-0.6 + 0.4)
    # at vmin pushing outward: v̇ = 0 (u = −1, mode b with d = −d̄)
    assert fb[2, 1] == 0.0 and fb[2, 3] == 0.0
    assert fa[2, 3] == pytest.approx(0.2)


# --- estimator ------------------------------------------------------------------------------


def test_estimator_is_the_one_of_sec_viii_and_validates():
    est = I.estimator()  # validates against the system (Def. 10 (ii), reset, q̄o)
    assert est.modes == (I.Q1, I.Q2, I.Q3)
    assert est.initial == I.Q1
    assert est.update(I.Q1, "y_cb") == I.Q2
    assert est.update(I.Q1, "y_b") == I.Q3
    assert est.update(I.Q2, "y_b") == I.Q3
    assert est.update(I.Q2, "y_cb") == I.Q2
    assert est.update(I.Q3, "y_cb") == I.Q3
    est.validate(I.system())
    # a variant going back from {b,c} to {a,b,c} breaks Def. 10 (ii): the validator must say so
    with pytest.raises(EstimatorError):
        Estimator(
            [I.Q1, I.Q2, I.Q3],
            ["y_cb", "y_b", "back"],
            {(I.Q1, "y_cb"): I.Q2, (I.Q2, "back"): I.Q1},
            system=I.system(),
        )


def test_rule_waits_for_a_full_window_and_uses_the_guard_band():
    p = I.IntersectionParams()
    rule = I.MovingAverageRule(p, I.estimator(p))
    rule.reset(4)
    w = p.window_steps
    # β exactly 0, exactly −d̄ (boundary cases: must not rule anything out), clearly < 0, < −d̄
    slopes = np.array([0.0, -p.d_bar, -0.1, -0.5])
    seen = []
    for k in range(w + 3):
        v2 = 20.0 + slopes * k * p.dt
        obs = np.column_stack([np.zeros(4), np.full(4, 10.0), np.zeros(4), v2])
        seen.append(rule.events(obs))
    seen = np.array(seen)
    assert np.all(seen[:w] == 0)  # nothing before T has elapsed
    assert np.all(seen[w:, 0] == 0)
    assert np.all(seen[w:, 1] == rule.y_cb)  # β = −d̄ only rules out a
    assert np.all(seen[w:, 2] == rule.y_cb)
    assert np.all(seen[w:, 3] == rule.y_b)
    assert rule.guard >= tolerances.EVENT_GUARD


def test_rule_rejects_bad_observations():
    rule = I.MovingAverageRule()
    rule.reset(2)
    with pytest.raises(StateError):
        rule.events(np.zeros((3, 4)))
    with pytest.raises(StateError):
        rule.events(np.array([[0, 1, 0, np.nan], [0, 1, 0, 1.0]]))


def _driver_runs(params, n, seed, disturbance, duration=40.0):
    """Random hidden-driver runs of vehicle 2 (no supervisor; vehicle 1 irrelevant here)."""
    rng = np.random.default_rng(seed)
    frac = rng.choice([0.0, 1.0, 0.5, 0.9, 0.1], n)
    v2 = params.vmin + frac * (params.vmax - params.vmin)
    x0 = np.column_stack([np.zeros(n), np.full(n, 10.0), np.zeros(n), v2])
    t_ac = rng.uniform(0, 20, n)
    t_ac[: n // 10] = 0.0  # starts in c
    t_cb = t_ac + rng.exponential(5.0, n)
    t_cb[n // 10 : n // 5] = t_ac[n // 10 : n // 5]  # a -> c -> b at one instant
    t_cb[n // 5 : n // 4] = math.inf  # never brakes
    loop = I.closed_loop(params, supervised=False)
    sc = Scenario(x0, np.column_stack([t_ac, t_cb]), duration, 0.0, disturbance, seed)
    return simulate(loop, sc)


def _true_mode_always_in_estimate(res) -> None:
    """Def. 10 (i): q(t_k) ∈ q̂(t_k) at every sample, for the mode before and after t_k.

    ``estimates[:, k]`` is the estimate after observing x(t_k); ``modes[:, k]`` is the mode on
    [t_k, t_k+1). The estimate at t_k must contain the mode that generated the data just before
    t_k (step k − 1) and the mode from t_k on (step k).
    """
    sets = res.extra["estimate_sets"]
    member = np.array([[m in q for m in res.mode_names] for q in sets])  # (M, K)
    ok_before = member[res.estimates[:, 1:], res.modes]
    ok_after = member[res.estimates[:, :-1], res.modes]
    assert ok_before.all(), np.argwhere(~ok_before)[:5]
    assert ok_after.all(), np.argwhere(~ok_after)[:5]


@pytest.mark.parametrize("disturbance", ["uniform", "bang-bang", -0.4, 0.4])
def test_estimator_contains_true_mode_over_random_driver_runs(disturbance):
    p = I.IntersectionParams()
    res = _driver_runs(p, 300, seed=11, disturbance=disturbance)
    _true_mode_always_in_estimate(res)
    v2 = res.states[:, :, 3]
    assert np.any(v2 == p.vmax) and np.any(v2 == p.vmin)  # both saturations were exercised
    reached = np.isfinite(res.estimate_switch_times)
    # the rule is not vacuous: a and {a, c} are ruled out in many runs
    assert reached[:, 1].mean() + reached[:, 2].mean() > 0.3
    if disturbance in ("uniform", "bang-bang", -0.4):
        assert reached[:, 2].mean() > 0.2


def test_estimator_correct_with_other_window_and_dt():
    p = I.IntersectionParams(dt=0.05, window=0.5, vmax=20.0)
    _true_mode_always_in_estimate(_driver_runs(p, 200, seed=5, disturbance="bang-bang", duration=30))


def test_adversarial_boundary_disturbance_never_rules_out_true_mode():
    """Mode c with d = −d̄ gives β = −d̄ exactly, mode a at vmax gives β = 0 exactly: the two
    boundary cases of the rule, where rounding would otherwise fire y_b / y_cb wrongly."""
    p = I.IntersectionParams()
    x0 = np.array([[0.0, 10.0, 0.0, p.vmax], [0.0, 10.0, 0.0, p.vmax], [0.0, 10.0, 0.0, 29.0]])
    sw = np.array([[math.inf, math.inf], [0.0, math.inf], [3.0, math.inf]])
    loop = I.closed_loop(p, supervised=False)
    res = simulate(loop, Scenario(x0, sw, 60.0, 0.0, lambda t, x, m: np.where(m == 0, 0.4, -0.4)))
    _true_mode_always_in_estimate(res)
    assert np.all(res.estimates[0] == 0)  # a at vmax: never leaves {a,b,c}
    assert set(np.unique(res.estimates[1]).tolist()) == {0, 1}  # c: reaches {b,c}, never {b}
    assert np.all(res.estimates[2] <= 1)
    assert np.any(res.estimates[2] == 1)


def test_braking_driver_is_detected_as_b():
    """Assumption 2 in action: mode b away from vmin is eventually identified."""
    p = I.IntersectionParams()
    x0 = np.array([[0.0, 10.0, 0.0, 25.0]])
    res = simulate(
        I.closed_loop(p, supervised=False), Scenario(x0, (2.0, 4.0), 12.0, 0.0, -0.1, 0)
    )
    t = res.estimate_switch_times[0]
    # in c with d = −0.1: β = −0.1 once the window holds no a: y_cb at ~3 s; b: β < −d̄ at ~5.x s
    assert 2.0 < t[1] <= 4.0 + 1e-9
    assert 4.0 < t[2] <= 4.0 + p.window + 1e-9


# --- capture sets ---------------------------------------------------------------------------


def _random_states(p, n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [
            rng.uniform(0, 600, n),
            rng.uniform(p.vmin, p.vmax, n),
            rng.uniform(0, 600, n),
            rng.uniform(p.vmin, p.vmax, n),
        ]
    )


def test_capture_sets_are_nested_and_contain_bad():
    p = I.IntersectionParams()
    cs = I.capture_sets(p)
    assert set(cs) == {I.Q1, I.Q2, I.Q3}
    x = _random_states(p, 200_000, 3)
    c1, c2, c3 = (np.asarray(cs[q].contains(x)) for q in (I.Q1, I.Q2, I.Q3))
    assert not np.any(c3 & ~c2) and not np.any(c2 & ~c1)  # Ĉ_{b} ⊆ Ĉ_{b,c} ⊆ Ĉ_{a,b,c}
    assert np.any(c1 & ~c2) and np.any(c2 & ~c3)  # and strictly so: the estimator pays off
    bad = I.system(p).unsafe.contains(x)
    assert np.all(c3[bad])  # Bad ⊆ Pre (Prop. 5 (i))
    for q in (I.Q1, I.Q2, I.Q3):  # Prop. 15: Ĉ = Pre_L ∩ Pre_H
        both = cs[q].pre_low.contains(x) & cs[q].pre_high.contains(x)
        assert np.array_equal(both, cs[q].contains(x))


def test_capture_sets_use_reach_acceleration_bounds():
    p = I.IntersectionParams()
    assert I.accel_bounds(I.Q1, p) == pytest.approx((-1.0, 1.0))
    assert I.accel_bounds(I.Q2, p) == pytest.approx((-1.0, 0.4))
    assert I.accel_bounds(I.Q3, p) == pytest.approx((-1.0, -0.2))
    cs = I.capture_sets(p)
    sup = I.supervisor(p)
    assert set(sup.estimates) == {I.Q1, I.Q2, I.Q3}
    for q in (I.Q1, I.Q2, I.Q3):
        assert cs[q].accel == pytest.approx(I.accel_bounds(q, p))
        assert sup.capture_set(q).accel == pytest.approx(cs[q].accel)  # one Ĉ for both tools
    with pytest.raises(ModelError):
        I.accel_bounds(frozenset({"z"}), p)


def test_capture_set_membership_matches_brute_force_for_vehicle1_constant_inputs():
    """Independent check of Ĉ_{b} on states where vehicle 1 is about to enter: a state outside
    Ĉ must be kept safe by u_L or u_H against every extremal vehicle-2 signal (a_high until s,
    then a_low), found here by exhaustive simulation on a time grid."""
    from hmhs.pre.order import advance

    p = I.IntersectionParams()
    cs = I.capture_sets(p)
    agent1, agent2 = I.agents(p)
    rng = np.random.default_rng(8)
    n = 250
    x = np.column_stack(
        [
            rng.uniform(380, 500, n), rng.uniform(5, 25, n),
            rng.uniform(380, 500, n), rng.uniform(5, 25, n),
        ]
    )
    lo, hi = I.accel_bounds(I.Q3, p)
    inside = np.asarray(cs[I.Q3].contains(x))
    dt, steps = 0.05, 1800
    switch = np.linspace(0, 60.0, 61)  # a_high on [0, s), a_low after

    def collides(u):
        shape = (n, switch.size)
        p1, v1 = (np.repeat(x[:, j, None], switch.size, 1) for j in (0, 1))
        p2, v2 = (np.repeat(x[:, j, None], switch.size, 1) for j in (2, 3))
        hit = np.zeros(shape, dtype=bool)
        for k in range(steps):
            a2 = np.broadcast_to(np.where(k * dt < switch, hi, lo), shape)
            p1, v1 = advance(agent1, p1, v1, np.full(shape, u), np.full(shape, dt))
            p2, v2 = advance(agent2, p2, v2, a2.copy(), np.full(shape, dt))
            hit |= (p1 >= p.L1) & (p1 <= p.U1) & (p2 >= p.L2) & (p2 <= p.U2)
        return hit.any(axis=1)

    hit_low, hit_high = collides(p.u_low), collides(p.u_high)
    # outside Ĉ: one of the two constant inputs is safe against all these signals
    assert not np.any(~inside & hit_low & hit_high)
    # inside Ĉ (away from the boundary, where the time grid is fine enough) both collide
    assert np.mean((hit_low & hit_high)[inside]) > 0.9
    assert inside.any() and (~inside).any()


def test_run_is_the_default_scenario_on_the_closed_loop():
    a = I.run(record=False)
    b = simulate(I.closed_loop(), I.default_scenario(), record=False)
    assert np.array_equal(a.final_state, b.final_state)
    assert a.overrides[0] == b.overrides[0] > 0
    assert I.run(supervised=False, record=False).collision[0]
