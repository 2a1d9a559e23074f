"""hmhs.scene + hmhs.supervisor.plans + simulate_scene: N = 1 identity, N-agent safety, Def. 10."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hmhs.errors import EstimatorError, ModelError, StateError
from hmhs.examples import intersection as ix
from hmhs.examples.paper_scene import paper_intersection
from hmhs.kinematics import LongitudinalDynamics
from hmhs.scene import Agent, ConflictZone, Mode, MovingAverageDetection, Scene
from hmhs.scenes import chain_agent, conflict_states, random_scene
from hmhs.simulate import SceneScenario, simulate, simulate_scene

SEED = 9


def _generic(scene: Scene):
    """The scene's supervisor with the Prop. 15 fast path switched off (the N-agent kernels)."""
    sup = scene.supervisor_ignoring(())
    assert sup._prop15 is not None
    sup._prop15 = None
    return sup


def _paper_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(200, 600, n), rng.uniform(2, 30, n),
                            rng.uniform(0, 600, n), rng.uniform(2, 30, n)])


# --- N = 1: the paper's intersection is Prop. 15 ------------------------------------------------


def test_paper_scene_capture_sets_identical_to_prop15() -> None:
    rng = np.random.default_rng(SEED)
    print("seed", SEED)
    x = _paper_states(rng, 100_000)
    # boundary-heavy extra states: the ego exactly at zone edges, equal speeds
    x[:2000, 0] = 500.0
    x[2000:4000, 0] = 550.0
    x[4000:6000, 2] = 500.0
    scene = paper_intersection()
    old = ix.capture_sets()
    generic = _generic(scene)
    for q in scene.estimators[0].modes:
        a = old[q].contains(x)
        assert 0.02 < a.mean() < 0.5  # the test is not vacuous
        for sup in (scene.supervisor(), generic):
            b = sup.capture_set((q,)).contains(x)
            assert np.array_equal(a, b), (sorted(q), int(np.sum(a != b)))


def test_paper_scene_decisions_identical_to_order_supervisor() -> None:
    rng = np.random.default_rng(SEED + 1)
    n = 100_000
    x = _paper_states(rng, n)
    ud = rng.uniform(-1.0, 1.0, n)
    scene = paper_intersection()
    old = ix.supervisor()
    new = _generic(scene)
    assert new.estimates[0] == old.estimates
    for j, q in enumerate(old.estimates):
        idx = np.full(n, j)
        u1, o1 = old.decide_batch(idx, x, ud)
        u2, o2 = new.decide_batch(idx[:, None], x, ud)
        assert 0.01 < o1.mean() < 0.5
        assert np.array_equal(u1, u2) and np.array_equal(o1, o2)
        u3, o3 = scene.supervisor().decide_batch(idx[:, None], x, ud)
        assert np.array_equal(u1, u3) and np.array_equal(o1, o3)
        for k in range(0, n, 499):
            assert old.decide(q, x[k], ud[k]) == new.decide((q,), x[k], ud[k])
            d = new.decide_windows(*new.windows((q,), x[k]), x[k, :2], x[k, :2], ud[k])
            assert (d.u, d.overridden) == (u1[k], o1[k])


@pytest.mark.parametrize("variant", [{}, {"supervised": False}, {"estimation": False}])
def test_paper_scene_run_summary_identical(variant: dict) -> None:
    sc = ix.default_scenario()
    old = simulate(ix.closed_loop(**variant), sc)
    new = simulate_scene(
        paper_intersection().closed_loop(**variant),
        SceneScenario(initial_state=sc.initial_state, switch_times=[sc.switch_times],
                      duration=sc.duration, desired_input=sc.desired_input,
                      disturbance=sc.disturbance, seed=sc.seed),
    )
    assert old.summary() == new.summary()
    assert np.array_equal(old.states, new.states)
    assert np.array_equal(old.in_capture, new.in_capture)
    assert np.array_equal(old.u_applied, new.u_applied)


# --- Def. 10 and the one dt --------------------------------------------------------------------


def test_replace_dt_rebuilds_rules_and_keeps_true_mode() -> None:
    """Issue 9: replace(..., dt=0.5) on the old loop excluded the true mode; a scene cannot."""
    scene = dataclasses.replace(paper_intersection(), dt=0.5)
    rule = scene.detection_rule(0)
    assert rule.window_steps == 2 and scene.supervisor().dt == 0.5
    rng = np.random.default_rng(SEED + 2)
    n = 200
    x0 = np.column_stack([np.full(n, 290.0), rng.uniform(5, 20, n), rng.uniform(0, 200, n),
                          rng.uniform(5, 28, n)])
    sw = np.sort(rng.uniform(0, 20, (n, 2)), axis=1)
    res = simulate_scene(scene.closed_loop(supervised=False),
                         SceneScenario(x0, switch_times=[sw], duration=30.0,
                                       disturbance="bang-bang", seed=3))
    est_sets = scene.estimators[0].modes
    names = scene.agents[0].mode_names
    inside = np.array([[names[res.modes[e, k, 0]] in est_sets[res.estimates[e, k + 1, 0]]
                        for k in range(res.steps)] for e in range(n)])
    assert inside.all()
    assert np.isfinite(res.estimate_switch_times[0][:, 2]).mean() > 0.3  # estimates do move


def test_window_not_multiple_of_dt_is_refused() -> None:
    with pytest.raises(ModelError, match=r"^window: must be a positive multiple of dt"):
        dataclasses.replace(paper_intersection(), dt=0.3)


def test_detection_rule_at_another_step_cannot_be_built() -> None:
    from hmhs.detection import MovingAverageThresholdRule

    class Foreign:
        def build(self, scene: Scene, agent: int) -> MovingAverageThresholdRule:
            return MovingAverageThresholdRule(1.0, 0.1, [(1, 0.0)], 30.0)  # ignores scene.dt

    base = paper_intersection()
    agent = dataclasses.replace(base.agents[0], detection=Foreign())
    scene = dataclasses.replace(base, agents=(agent,), dt=0.5)
    with pytest.raises(ModelError, match=r"^vehicle2\.detection: built a rule sampled at another"):
        scene.detection_rule(0)


def test_thresholds_that_break_def10_are_refused() -> None:
    base = paper_intersection()
    agent = dataclasses.replace(base.agents[0],
                                detection=MovingAverageDetection({"y_cb": 0.1, "y_b": -0.4}))
    with pytest.raises(EstimatorError, match=r"^vehicle2\.detection\.thresholds\['y_cb'\]"):
        _ = dataclasses.replace(base, agents=(agent,)).estimators


def test_product_estimator_keeps_every_true_mode() -> None:
    """Product of Def.-10 estimators: the true joint mode stays inside the joint estimate."""
    scene = random_scene(4, 3, dt=0.1)
    rng = np.random.default_rng(SEED + 3)
    n = 300
    x0 = np.column_stack([np.zeros(n), rng.uniform(5, 20, n)]
                         + [c for _ in range(3) for c in (rng.uniform(0, 100, n),
                                                          rng.uniform(3, 24, n))])
    sw = [np.sort(rng.uniform(0, 15, (n, 2)), axis=1) for _ in range(3)]
    res = simulate_scene(scene.closed_loop(supervised=False),
                         SceneScenario(x0, switch_times=sw, duration=20.0, disturbance="bang-bang",
                                       seed=5))
    moved = 0
    for i, (a, est) in enumerate(zip(scene.agents, scene.estimators, strict=True)):
        names = np.array(a.mode_names)
        sets = est.modes
        e_after = res.estimates[:, 1:, i]
        for e in range(n):
            for k in range(res.steps):
                assert names[res.modes[e, k, i]] in sets[e_after[e, k]]
        moved += int(np.sum(e_after[:, -1] > 0))
    assert moved > n  # the estimates refine in many episodes


# --- N agents: safety from outside the capture set -----------------------------------------------


def _initial_states(scene: Scene, rng: np.random.Generator, n: int) -> np.ndarray:
    return conflict_states(scene, rng, n)


def _adversary(scene: Scene, rng: np.random.Generator):
    """Bang-bang agents that chase the ego's occupancy, and mode switches timed near the zones."""
    na = scene.n_agents
    dbar = np.array([a.d_bar for a in scene.agents])

    def disturbance(t: float, x: np.ndarray, modes: np.ndarray) -> np.ndarray:
        d = np.empty((x.shape[0], na))
        for i, a in enumerate(scene.agents):
            z = a.zones[0]
            t_ego = (z.ego[0] - x[:, 0]) / np.maximum(x[:, 1], 0.5)
            t_me = (z.agent[0] - x[:, 2 + 2 * i]) / np.maximum(x[:, 3 + 2 * i], 0.5)
            d[:, i] = np.where(t_me > t_ego, dbar[i], -dbar[i])
        flip = rng.random(d.shape) < 0.1
        return np.where(flip, -d, d)

    def switches(t: float, x: np.ndarray, modes: np.ndarray) -> np.ndarray:
        out = modes.copy()
        for i, a in enumerate(scene.agents):
            near = np.abs(a.zones[0].agent[0] - x[:, 2 + 2 * i]) < 25.0
            go = (rng.random(x.shape[0]) < np.where(near, 0.3, 0.01)) & (out[:, i] < 2)
            out[go, i] += 1
        return out

    return disturbance, switches


@pytest.mark.parametrize("dt", [0.05, 0.1, 0.5])
@pytest.mark.parametrize("n_agents", [2, 3])
def test_random_scenes_never_collide_from_outside_the_capture_set(dt: float, n_agents: int) -> None:
    seed = 100 + n_agents * 10 + int(dt * 100)
    print("seed", seed)
    rng = np.random.default_rng(seed)
    scene = random_scene(seed, n_agents, dt=dt, two_zone_agent=n_agents == 2)
    n = 150
    x0 = _initial_states(scene, rng, n)
    dist, sw = _adversary(scene, rng)
    des = lambda t, x: rng.uniform(-2.0, 1.5, x.shape[0])  # noqa: E731 (a random driver)
    res = simulate_scene(scene.closed_loop(),
                         SceneScenario(x0, switch_times=sw, duration=25.0, desired_input=des,
                                       disturbance=dist, seed=seed), record=False)
    safe = ~res.initial_in_capture
    assert safe.sum() > n // 3
    assert not np.any(res.collision[safe]), np.flatnonzero(res.collision & safe)
    assert res.overrides[safe].sum() > 0  # the supervisor had to act
    # the same episodes without the supervisor do collide (the conflicts are real)
    alone = simulate_scene(scene.closed_loop(supervised=False),
                           SceneScenario(x0, switch_times=sw, duration=25.0, desired_input=des,
                                         disturbance=dist, seed=seed), record=False)
    assert alone.collision.any()


def test_negative_control_supervisor_ignoring_an_agent_collides() -> None:
    seed = 77
    rng = np.random.default_rng(seed)
    scene = random_scene(seed, 2, dt=0.1)
    n = 300
    x0 = _initial_states(scene, rng, n)
    dist, sw = _adversary(scene, rng)
    sc = SceneScenario(x0, switch_times=sw, duration=25.0, desired_input=1.5, disturbance=dist,
                       seed=seed)
    full = simulate_scene(scene.closed_loop(), sc, record=False)
    blind = simulate_scene(scene.closed_loop(ignore_agents=(1,)), sc, record=False)
    safe = ~full.initial_in_capture
    assert not np.any(full.collision[safe])
    assert np.any(blind.collision[safe])
    assert set(blind.collision_zone[blind.collision & safe]) == {1}  # the ignored zone


def test_stopping_agents_vmin_zero() -> None:
    """SUMO-like drivers that stop (vmin = 0): infinite windows, no division by zero, safe."""
    seed = 31
    rng = np.random.default_rng(seed)
    scene = random_scene(seed, 2, dt=0.1, vmin=0.0)
    n = 150
    x0 = _initial_states(scene, rng, n)
    dist, sw = _adversary(scene, rng)
    res = simulate_scene(scene.closed_loop(),
                         SceneScenario(x0, switch_times=sw, duration=30.0, desired_input=1.0,
                                       disturbance=dist, seed=seed))
    safe = ~res.initial_in_capture
    assert safe.sum() > 20 and not np.any(res.collision[safe])
    assert np.any(res.states[:, :, 3] == 0.0)  # some agent did stop
    assert np.any(np.isinf(res.windows[..., 1]))  # ... and may stay in its zone for ever


# --- controller and API ------------------------------------------------------------------------


def test_controller_matches_closed_loop() -> None:
    scene = paper_intersection()
    sc = ix.default_scenario()
    res = simulate_scene(scene, SceneScenario(sc.initial_state, switch_times=[sc.switch_times],
                                              duration=20.0, desired_input=0.4, seed=0))
    ctl = scene.controller()
    ctl.reset()
    for k in range(res.steps):
        step = ctl.step(res.states[0, k], 0.4)
        assert step.u == res.u_applied[0, k]
        assert step.overridden == res.overridden[0, k]
        assert step.in_capture == res.in_capture[0, k]
        assert step.estimate == (scene.estimators[0].modes[res.estimates[0, k, 0]],)
        if not step.in_capture and math.isfinite(step.margin):
            assert step.margin > 0
    ctl.reset()
    assert ctl.estimate == scene.initial_estimate


def test_decide_windows_zero_error_is_plain_decision() -> None:
    scene = random_scene(5, 3)
    sup = scene.supervisor()
    rng = np.random.default_rng(SEED + 4)
    x = _initial_states(scene, rng, 300)
    est = scene.initial_estimate
    for k in range(x.shape[0]):
        ud = float(rng.uniform(-2, 1.5))
        t_in, t_out = sup.windows(est, x[k])
        d1 = sup.decide(est, x[k], ud)
        d2 = sup.decide_windows(t_in, t_out, x[k, :2], x[k, :2], ud)
        assert (d1.u, d1.overridden) == (d2.u, d2.overridden)
    idx = np.zeros((x.shape[0], 3), dtype=np.int64)
    ud = rng.uniform(-2, 1.5, x.shape[0])
    t_in, t_out = sup.windows_batch(idx, x)
    u1, o1 = sup.decide_batch(idx, x, ud)
    u2, o2, m2 = sup.decide_windows_batch(t_in, t_out, x[:, :2], x[:, :2], ud, margin=True)
    assert np.array_equal(u1, u2) and np.array_equal(o1, o2) and o1.any()
    # robust use: a worse corner for each constraint can only refuse more
    u3, o3, _ = sup.decide_windows_batch(t_in - 0.5, t_out + 0.5, x[:, :2] - [1.0, 0.0],
                                         x[:, :2] + [1.0, 0.0], ud)
    assert np.all(o3[o1]) and o3.sum() > o1.sum()


def test_switch_once_family_is_less_conservative_and_contains_constant_decisions() -> None:
    scene = random_scene(6, 2)
    const = dataclasses.replace(scene, family="constant")
    rng = np.random.default_rng(SEED + 5)
    x = _initial_states(scene, rng, 20_000)
    c_sw = scene.capture_set(scene.initial_estimate).contains(x)
    c_co = const.capture_set(const.initial_estimate).contains(x)
    assert np.all(c_sw <= c_co) and c_sw.sum() < c_co.sum()


@pytest.mark.parametrize(
    ("make", "exc", "match"),
    [
        (lambda: ConflictZone((5.0, 1.0), (0.0, 1.0)), ModelError, r"^ego: must satisfy lo < hi"),
        (lambda: Mode("a", float("nan")), ModelError, r"^a\.beta: must be finite"),
        (lambda: Agent("x", LongitudinalDynamics(1, 2), (), 0.1, ()), ModelError, r"^x\.modes"),
        (lambda: Agent("x", LongitudinalDynamics(1, 2), (Mode("a", 0.0),), -1.0,
                       (ConflictZone((0, 1), (0, 1)),)), ModelError, r"^x\.d_bar: must be >= 0"),
        (lambda: Scene(LongitudinalDynamics(1, 2), (-1, 1), (), 0.1), ModelError, r"^agents"),
        (lambda: dataclasses.replace(paper_intersection(), dt=0.0), ModelError, r"^dt: must be > 0"),
        (lambda: dataclasses.replace(paper_intersection(), family="greedy"), ModelError,
         r"^family: must be one of"),
        (lambda: paper_intersection().capture_set(({"a"},)), EstimatorError, r"^estimate\[0\]"),
        (lambda: paper_intersection().supervisor().decide((ix.Q1,), [1, 2, 3], 0.0), StateError,
         r"^state: must"),
        (lambda: paper_intersection().supervisor().decide((ix.Q1,), [1, 50, 3, 4], 0.0),
         StateError, r"^state\[1\]: speed must be"),
        (lambda: paper_intersection().supervisor().decide((ix.Q1,), [1, 5, 3, 4], 7.0),
         StateError, r"^u_desired: must be finite and in"),
        (lambda: paper_intersection().controller().step([1, 5, np.nan, 4], 0.0), StateError,
         r"^state\[2\]: must be finite"),
        (lambda: simulate_scene(paper_intersection(), SceneScenario([0, 5, 0, 5],
                                                                      switch_times=[[1.0]])),
         Exception, r"^switch_times\[0\]: must have shape"),
    ],
)
def test_bad_input_one_line_errors(make, exc, match) -> None:
    with pytest.raises(exc, match=match) as info:
        make()
    assert "\n" not in str(info.value)


def test_chain_agent_builds() -> None:
    a = chain_agent("w", LongitudinalDynamics(2, 20), (0.5, 0.0, -0.5), 0.3,
                    (ConflictZone((0, 1), (0, 1)),))
    s = Scene(LongitudinalDynamics(2, 20), (-1, 1), (a,), 0.1)
    assert s.plan_family == "constant" and len(s.estimators[0].modes) == 3
