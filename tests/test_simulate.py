"""Closed-loop simulation (hmhs.simulate): exact collision check, batch semantics, safety."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmhs.errors import ConfigError, StateError
from hmhs.examples import intersection as I
from hmhs.pre.order import advance
from hmhs.simulate import Scenario, separation, simulate, step_collision

# --- exact collision detection --------------------------------------------------------------


def _one_step(loop, x0, u, accel2):
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = x0.shape[0]
    u = np.broadcast_to(np.asarray(u, dtype=float), (n,)).copy()
    accel2 = np.broadcast_to(np.asarray(accel2, dtype=float), (n,)).copy()
    dt = np.full(n, loop.dt)
    p1, v1 = advance(loop.agent1, x0[:, 0], x0[:, 1], u, dt)
    p2, v2 = advance(loop.agent2, x0[:, 2], x0[:, 3], accel2, dt)
    return x0, np.column_stack([p1, v1, p2, v2]), u, accel2


def _dense_collision(loop, x0, u, accel2, samples=2001):
    """Brute force: both inside at one of ``samples`` instants of the step."""
    s = np.linspace(0.0, loop.dt, samples)
    n = x0.shape[0]
    S = np.broadcast_to(s, (n, samples))
    rep = lambda a: np.repeat(a[:, None], samples, 1)  # noqa: E731
    p1, _ = advance(loop.agent1, rep(x0[:, 0]), rep(x0[:, 1]), rep(u), S.copy())
    p2, _ = advance(loop.agent2, rep(x0[:, 2]), rep(x0[:, 3]), rep(accel2), S.copy())
    (l1, h1), (l2, h2) = loop.conflict1, loop.conflict2
    return ((p1 >= l1) & (p1 <= h1) & (p2 >= l2) & (p2 <= h2)).any(axis=1)


def test_in_step_collision_that_samples_miss_is_caught():
    p = I.IntersectionParams(dt=1.0, window=1.0)
    loop = I.closed_loop(p, supervised=False)
    # vehicle 1 inside [500, 550] for s in [0, 1/6]; vehicle 2 inside from s = 0.1 on
    x0, x1, u, a2 = _one_step(loop, [[545.0, 30.0, 497.0, 30.0], [545.0, 30.0, 494.0, 30.0]], 1.0, 0.6)
    both = lambda x: (x[:, 0] >= 500) & (x[:, 0] <= 550) & (x[:, 2] >= 500) & (x[:, 2] <= 550)  # noqa: E731
    assert not both(x0).any() and not both(x1).any()  # neither sample sees a collision
    assert np.all(separation(loop, x0) > 0) and np.all(separation(loop, x1) > 0)
    # ... but the first pair overlaps on [0.1, 1/6]; the second (enters at 0.2) does not
    assert step_collision(loop, x0, x1, u, a2).tolist() == [True, False]
    assert _dense_collision(loop, x0, u, a2).tolist() == [True, False]
    # the same through simulate: collision flagged, separation capped at 0
    res = simulate(loop, Scenario([[545.0, 30.0, 497.0, 30.0], [545.0, 30.0, 494.0, 30.0]],
                                  (math.inf, math.inf), 3.0, 1.0, 0.0))
    assert res.collision.tolist() == [True, False]
    assert res.collision_time[0] == 0.0 and np.isnan(res.collision_time[1])
    assert res.min_separation[0] <= 0.0 < res.min_separation[1]
    assert np.all(separation(loop, res.states[0]) > 0)  # sampled separation alone would miss it


def test_collision_check_agrees_with_dense_sampling():
    p = I.IntersectionParams(dt=0.5, window=1.0)
    loop = I.closed_loop(p, supervised=False)
    rng = np.random.default_rng(4)
    n = 1500
    x0 = np.column_stack(
        [
            rng.uniform(480, 560, n), rng.uniform(p.vmin, p.vmax, n),
            rng.uniform(480, 560, n), rng.uniform(p.vmin, p.vmax, n),
        ]
    )
    u = rng.uniform(-1, 1, n)
    a2 = rng.uniform(-1, 1, n)
    x0, x1, u, a2 = _one_step(loop, x0, u, a2)
    exact = step_collision(loop, x0, x1, u, a2)
    dense = _dense_collision(loop, x0, u, a2)
    assert np.all(exact[dense])  # never misses a collision brute force sees
    # extra detections are only grazing contacts shorter than the brute-force spacing
    assert np.mean(exact != dense) < 0.005
    assert 0.1 < exact.mean() < 0.9


def test_separation_definition():
    loop = I.closed_loop(supervised=False)
    x = np.array(
        [
            [520.0, 5, 520.0, 5],  # inside: negative
            [490.0, 5, 520.0, 5],  # 10 m before zone 1, inside zone 2
            [490.0, 5, 470.0, 5],  # outside both: L∞ distance to the box
            [560.0, 5, 530.0, 5],  # past zone 1
        ]
    )
    assert separation(loop, x).tolist() == [-20.0, 10.0, 30.0, 10.0]


# --- scenario semantics -----------------------------------------------------------------------


def _loop(params=None, supervised=True):
    return I.closed_loop(params, supervised=supervised)


def test_switch_times_take_effect_at_the_next_sample():
    loop = _loop(supervised=False)
    x0 = [0.0, 10.0, 0.0, 10.0]
    res = simulate(loop, Scenario(np.tile(x0, (3, 1)), [[0.55, 0.6], [0.0, 2.0], [1.0, 1.0]], 3.0))
    m = res.modes
    assert m[0, :6].tolist() == [0] * 6 and m[0, 6:].tolist() == [2] * 24  # a, then c and b at 0.6
    assert m[1, 0] == 1 and m[1, 20] == 2  # t_ac = 0: starts in c
    assert m[2, 9] == 0 and m[2, 10] == 2  # both switches at one instant
    assert res.mode_switch_times[0].tolist() == pytest.approx([0.6, 0.6])
    assert res.mode_switch_times[2].tolist() == pytest.approx([1.0, 1.0])


def test_feedback_timed_switches():
    loop = _loop(supervised=False)

    def sigma(t, x, mode):  # one σ at t = 0.3 and one at t = 0.7
        return np.full(x.shape[0], int(abs(t - 0.3) < 1e-9 or abs(t - 0.7) < 1e-9))

    res = simulate(loop, Scenario([0.0, 10.0, 0.0, 10.0], sigma, 1.0))
    assert res.modes[0].tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2, 2]
    with pytest.raises(ConfigError):
        simulate(loop, Scenario([0.0, 10.0, 0.0, 10.0], lambda t, x, m: -np.ones(1), 1.0))


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"initial_state": [0.0, 10.0, 0.0]}, StateError),
        ({"initial_state": [0.0, 40.0, 0.0, 10.0]}, StateError),
        ({"initial_state": [0.0, 10.0, np.nan, 10.0]}, StateError),
        ({"desired_input": 2.0}, StateError),
        ({"desired_input": lambda t, x: np.full(3, 0.0)}, StateError),
        ({"disturbance": 0.5}, StateError),
        ({"disturbance": "gauss"}, ConfigError),
        ({"switch_times": (3.0, 1.0)}, ConfigError),
        ({"switch_times": (1.0,)}, ConfigError),
        ({"switch_times": (-1.0, 1.0)}, ConfigError),
        ({"duration": 0.0}, ConfigError),
        ({"duration": float("nan")}, ConfigError),
    ],
)
def test_bad_scenarios_raise_typed_errors(kwargs, error):
    base = {"initial_state": [0.0, 10.0, 0.0, 10.0], "duration": 1.0}
    base.update(kwargs)
    with pytest.raises(error) as info:
        simulate(_loop(supervised=False), Scenario(**base))
    assert "\n" not in str(info.value)


def _adversary(params):
    """Disturbance pushing vehicle 2 towards vehicle 1's arrival time at the conflict zone."""

    def d(t, x, mode):
        tau1 = (params.L1 - x[:, 0]) / x[:, 1]
        tau2 = (params.L2 - x[:, 2]) / x[:, 3]
        return np.where(tau2 > tau1, params.d_bar, -params.d_bar)

    return d


def test_batch_equals_scalar_runs():
    p = I.IntersectionParams()
    loop = _loop(p)
    rng = np.random.default_rng(2)
    x0 = np.column_stack(
        [rng.uniform(250, 350, 5), rng.uniform(5, 20, 5), rng.uniform(200, 350, 5), rng.uniform(5, 20, 5)]
    )
    sw = np.column_stack([rng.uniform(0, 5, 5), rng.uniform(5, 10, 5)])
    des = lambda t, x: 0.5 * np.sin(0.3 * t + x[:, 0] / 100.0)  # noqa: E731
    batch = simulate(loop, Scenario(x0, sw, 20.0, des, _adversary(p)))
    for i in range(5):
        one = simulate(loop, Scenario(x0[i], sw[i], 20.0, des, _adversary(p)))
        assert np.array_equal(one.states[0], batch.states[i])
        assert np.array_equal(one.estimates[0], batch.estimates[i])
        assert np.array_equal(one.u_applied[0], batch.u_applied[i])
        assert one.min_separation[0] == batch.min_separation[i]
    small = simulate(loop, Scenario(x0, sw, 20.0, des, _adversary(p)), record=False)
    assert small.states is None
    assert np.array_equal(small.final_state, batch.final_state)
    assert np.array_equal(small.overrides, batch.overrides)


def test_seeds_are_reproducible_and_recorded():
    loop = _loop()
    sc = lambda seed: Scenario([300.0, 10.0, 100.0, 20.0], (3.0, 6.0), 10.0, 0.2, "uniform", seed)  # noqa: E731
    a, b, c = simulate(loop, sc(7)), simulate(loop, sc(7)), simulate(loop, sc(8))
    assert np.array_equal(a.disturbance, b.disturbance) and np.array_equal(a.states, b.states)
    assert not np.array_equal(a.disturbance, c.disturbance)
    assert a.summary()["seed"] == 7
    bang = simulate(loop, Scenario([300.0, 10.0, 100.0, 20.0], (3.0, 6.0), 10.0, 0.2, "bang-bang", 1))
    assert set(np.unique(np.abs(bang.disturbance)).tolist()) == {0.4}


# --- safety of the closed loop (Thm. 2 with the estimator of Sec. VIII) ----------------------


def _safety_campaign(params, n, seed, disturbance, switch, desired):
    rng = np.random.default_rng(seed)
    # conflict-prone starts: vehicle 2 placed to reach its zone about when vehicle 1 reaches its
    p1 = rng.uniform(250, 450, n)
    v1 = rng.uniform(params.vmin + 3, params.vmax, n)
    v2 = rng.uniform(params.vmin + 3, params.vmax, n)
    tau = (params.L1 - p1) / v1 + rng.uniform(-3, 3, n)
    p2 = np.clip(params.L2 - v2 * tau, 0.0, params.L2 - 1.0)
    x0 = np.column_stack([p1, v1, p2, v2])
    if switch == "random":
        t_ac = rng.uniform(0, 15, n)
        sw = np.column_stack([t_ac, t_ac + rng.exponential(4.0, n)])
    elif switch == "grid":  # adversarially timed: every (t_ac, t_cb) pair on a grid
        ts = np.arange(0.0, 12.0, 1.5)
        pairs = np.array([(a, b) for a in ts for b in ts if b >= a])
        sw = pairs[rng.integers(0, len(pairs), n)]
    else:
        sw = switch
    sc = Scenario(x0, sw, 30.0, desired, disturbance, seed, episodes=n)
    sup = simulate(I.closed_loop(params), sc)
    alone = simulate(I.closed_loop(params, supervised=False), sc, record=False)
    return sup, alone


def _adversarial_switch(params):
    """σ when vehicle 2 would arrive before vehicle 1 (slowing down makes them meet)."""

    def sigma(t, x, mode):
        tau1 = (params.L1 - x[:, 0]) / x[:, 1]
        tau2 = (params.L2 - x[:, 2]) / x[:, 3]
        return (tau2 < tau1).astype(int)

    return sigma


def _aggressive(t, x):
    return np.ones(x.shape[0])


@pytest.mark.parametrize(
    ("dt", "disturbance", "switch", "desired"),
    [
        (0.1, "uniform", "random", 0.3),
        (0.1, "bang-bang", "grid", _aggressive),
        (0.1, "adversary", "adversary", _aggressive),
        (0.05, "adversary", "grid", 0.0),
        (0.25, "bang-bang", "adversary", _aggressive),
        (0.5, "uniform", "grid", lambda t, x: np.where(np.sin(t) > 0, 1.0, -0.5)),
    ],
)
def test_supervised_loop_never_collides_from_safe_states(dt, disturbance, switch, desired):
    p = I.IntersectionParams(dt=dt, window=1.0)
    dist = _adversary(p) if disturbance == "adversary" else disturbance
    sw = _adversarial_switch(p) if switch == "adversary" else switch
    sup, alone = _safety_campaign(p, 250, seed=round(dt * 100), disturbance=dist, switch=sw, desired=desired)
    safe = ~sup.initial_in_capture
    assert safe.sum() > 50
    assert not np.any(sup.collision[safe])
    # Thm. 2 invariant: the state never enters the current capture set Ĉ_q̂(t)
    assert not np.any(sup.in_capture[safe])
    # the test is not vacuous: the same drivers without the supervisor do collide
    assert alone.collision[safe].mean() > 0.05
    assert sup.overrides[safe].sum() > 0


# --- the default scenario of `hmhs run intersection` -------------------------------------------


def test_default_scenario_shows_the_estimator_at_work():
    p = I.IntersectionParams()
    sc = I.default_scenario()
    sup = simulate(I.closed_loop(p), sc)
    alone = simulate(I.closed_loop(p, supervised=False), sc)
    frozen = simulate(I.closed_loop(p, estimation=False), sc)
    assert not sup.initial_in_capture[0]
    assert not sup.collision[0] and not frozen.collision[0]
    t = sup.estimate_switch_times[0]
    assert 0 == t[0] < t[1] < t[2] < sc.duration  # q̂1 -> q̂2 -> q̂3 during the run
    assert sup.overrides[0] > 0
    assert frozen.overrides[0] > 2 * sup.overrides[0]  # the estimator spares interventions
    # the conflict is real: the driver alone collides or comes within the margin, for any seed
    for seed in range(5):
        run = simulate(I.closed_loop(p, supervised=False), I.default_scenario(seed=seed), record=False)
        assert run.collision[0] or run.min_separation[0] < I.NEAR_MISS_MARGIN
    assert alone.collision[0]  # seed 0 collides
    # with the estimator vehicle 1 crosses first; with the estimate frozen it has to yield
    ct, cf = sup.conflict_times(), frozen.conflict_times()
    assert ct["vehicle1"][1] <= ct["vehicle2"][0]
    assert cf["vehicle1"][0] >= cf["vehicle2"][1] - p.dt
