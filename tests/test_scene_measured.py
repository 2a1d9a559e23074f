"""The N-agent closed loop and online controller under measurement errors, delays and drivers who
leave the model (issue 10 on scenes: hmhs.supervisor.robust.SceneMeasuredController)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmhs.errors import ModelError
from hmhs.measurement import ErrorSetting, MeasurementModel, Sensor, SensorErrors
from hmhs.scenes.random import conflict_states, random_scene
from hmhs.simulate import SceneScenario, simulate_scene

SEED = 20261219
FIELDS = ("states", "estimates", "in_capture", "u_applied", "overridden", "collision",
          "min_separation", "estimates", "beta")


def _scenario(scene, n, seed, duration=30.0, outside=False, **kw):
    rng = np.random.default_rng(seed)
    x0 = conflict_states(scene, rng, 4 * n)
    if outside:  # starts outside the capture set of the initial estimate (as campaigns draw them)
        x0 = x0[~scene.capture_set(scene.initial_estimate).contains(x0)]
    x0 = x0[:n]
    assert x0.shape[0] == n
    # a -> c -> b switches at random times: the estimates move during the run
    sw = [np.sort(rng.uniform(0.0, 20.0, (n, 2)), axis=1) for _ in scene.agents]
    return SceneScenario(initial_state=x0, switch_times=sw, duration=duration,
                         desired_input=lambda t, x: np.full(x.shape[0], scene.u_bounds[1]),
                         disturbance="bang-bang", seed=seed, **kw)


@pytest.mark.parametrize("n_agents", [1, 3])
def test_zero_model_is_bit_identical(n_agents):
    """A zero model goes through the filter, the monitors and the box decisions and gives the
    plain loop's results bit for bit (issue 10: today's results exactly)."""
    scene = random_scene(SEED, n_agents)
    sc = _scenario(scene, 40, SEED)
    plain = simulate_scene(scene.closed_loop(), sc)
    zero = simulate_scene(dataclasses.replace(scene, measurement=MeasurementModel()).closed_loop(), sc)
    assert zero.sensing is not None and plain.sensing is None
    for f in FIELDS:
        assert np.array_equal(getattr(plain, f), getattr(zero, f), equal_nan=True), f
    assert plain.overrides.sum() > 0
    assert not zero.sensing["flagged"].any()
    # a point box admits no input exactly when the state is in the capture set
    assert np.array_equal(zero.sensing["initial_infeasible"], zero.initial_in_capture)


@pytest.mark.parametrize("policy", ["random", "bias", "adversarial"])
def test_robust_loop_is_safe_and_ignoring_the_errors_is_not(policy):
    """Errors at the largest level (1 m / 0.1 m/s) and both delays 0.3 s, three agents: no
    collision from an initially feasible start, the true mode is never outside the estimate; the
    negative control (same errors, ignored) collides."""
    scene = random_scene(SEED + 1, 3)
    sc = _scenario(scene, 60, SEED + 1, outside=True)
    model = MeasurementModel(1.0, 0.1, 0.3, 0.3)
    res = {}
    for robust in (True, False):
        es = ErrorSetting(model, policy=policy, robust=robust, seed=SEED)
        res[robust] = simulate_scene(scene.closed_loop(errors=es), sc)
    r = res[True]
    ok = ~r.sensing["initial_infeasible"]
    assert ok.sum() >= 30
    assert not r.collision[ok].any()
    assert not r.sensing["flagged"].any()  # in-model drivers are never flagged
    for i, a in enumerate(scene.agents):
        sets = scene.estimators[i].modes
        mode = r.modes[:, :, i]
        est = r.estimates[:, :-1, i]
        inside = np.array([[a.mode_names[m] in sets[e] for m, e in zip(mr, er, strict=True)]
                           for mr, er in zip(mode, est, strict=True)])
        assert inside.all(), a.name
    assert res[False].collision.sum() > 0


def test_drivers_outside_the_model_are_flagged_and_the_envelope_keeps_the_run_safe():
    """Agents braking and accelerating 2 m/s^2 beyond every mode band: the monitor flags them
    (time and agent recorded); with an envelope that contains their behaviour the supervisor
    falls back to it and no episode whose boxes stayed feasible collides."""
    scene = random_scene(SEED + 2, 2)
    n = 80
    extra = 2.0
    rng = np.random.default_rng(SEED + 2)
    x0 = conflict_states(scene, rng, n)
    bound = [a.d_bar + extra for a in scene.agents]
    sign = np.where(rng.random((n, 2)) < 0.5, -1.0, 1.0)

    def dist(t, x, m):
        return sign * np.array(bound) * (t >= 2.0) + 0.0 * (t < 2.0)

    sc = SceneScenario(initial_state=x0, duration=30.0, desired_input=scene.u_bounds[1],
                       disturbance=dist, seed=1, disturbance_bound=bound)
    model = MeasurementModel(0.1, 0.02)
    hull = [a.accel_bounds(a.mode_names) for a in scene.agents]
    env = tuple((lo - extra - 0.5, hi + extra + 0.5) for lo, hi in hull)
    agents = tuple(dataclasses.replace(a, envelope=e) for a, e in zip(scene.agents, env, strict=True))
    with_env = dataclasses.replace(scene, measurement=model, agents=agents)
    r = simulate_scene(with_env.closed_loop(errors=ErrorSetting(model, seed=2)), sc)
    s = r.sensing
    assert s["flagged"].all()  # every agent of every episode left the model and was caught
    assert np.all(s["first_violation_time"] >= 2.0) and np.all(s["first_violation_time"] <= 3.0)
    assert {v["agent"] for v in s["violations"]} == {0, 1}
    safe = ~s["infeasible"] & ~s["initial_infeasible"]
    assert safe.sum() >= 20
    assert not r.collision[safe].any()
    summ = r.summary()["sensing"]["model_violations"]
    assert summ["agent1"]["flagged"] == n and summ["agent2"]["first_violation_time"] >= 2.0
    # without the envelope the flag is recorded, the supervisor keeps trusting the modes
    no_env = dataclasses.replace(scene, measurement=model)
    r2 = simulate_scene(no_env.closed_loop(errors=ErrorSetting(model, seed=2)), sc)
    assert r2.sensing["flagged"].all()
    assert r2.collision[safe].sum() > 0


def test_controller_matches_the_closed_loop_step_by_step():
    """SceneController (the integrations' API) with the measurement model, fed the readings of the
    simulated sensor, decides exactly as the batch closed loop (one episode)."""
    scene = random_scene(SEED + 3, 2)
    model = MeasurementModel(0.5, 0.05, 0.2, 0.1)
    es = ErrorSetting(model, policy="random", seed=7)
    loop = scene.closed_loop(errors=es)
    batch = _scenario(scene, 10, SEED + 3, duration=20.0)
    for j in range(10):  # an episode where the supervisor overrides
        sc = dataclasses.replace(batch, initial_state=batch.initial_state[j],
                                 switch_times=[s[j] for s in batch.switch_times])
        r = simulate_scene(loop, sc)
        if r.overridden.any():
            break
    ctl = loop.scene.controller()
    sensor = loop.sensor(1)
    for k in range(r.steps):
        y = sensor.observe(r.states[:, k])
        step = ctl.step(y[0], float(r.u_desired[0, k]))
        assert step.u == r.u_applied[0, k] and step.overridden == r.overridden[0, k], k
        assert ctl.estimate == tuple(scene.estimators[i].modes[r.estimates[0, k, i]]
                                     for i in range(scene.n_agents))
    assert r.overridden.any()


def test_controller_without_errors_is_the_plain_controller():
    scene = random_scene(SEED + 4, 2)
    zero = dataclasses.replace(scene, measurement=MeasurementModel())
    a, b = scene.controller(), zero.controller()
    rng = np.random.default_rng(SEED + 4)
    x = conflict_states(scene, rng, 60)
    for k in range(x.shape[0]):
        ud = float(rng.uniform(*scene.u_bounds))
        sa, sb = a.step(x[k], ud), b.step(x[k], ud)
        assert (sa.u, sa.overridden, sa.estimate, sa.in_capture) == (sb.u, sb.overridden,
                                                                     sb.estimate, sb.in_capture)


def test_scene_refuses_bad_models_and_envelopes():
    scene = random_scene(SEED, 2)
    with pytest.raises(ModelError, match=r"^measurement\.measurement_delay: must be a multiple of dt"):
        dataclasses.replace(scene, measurement=MeasurementModel(0.1, 0.01, 0.15))
    with pytest.raises(ModelError, match=r"^measurement\.position_error: must hold 1 or 3 bounds"):
        dataclasses.replace(scene, measurement=MeasurementModel((0.1, 0.2), 0.01))
    a = scene.agents[0]
    with pytest.raises(ModelError, match=r"^agent1\.envelope: must contain every mode band"):
        dataclasses.replace(a, envelope=(-0.1, 0.1))
    with pytest.raises(ModelError, match=r"^agent1\.envelope\.high: must be > envelope\.low"):
        dataclasses.replace(a, envelope=(1.0, -1.0))


def test_sensor_errors_stay_inside_the_bounds_for_n_agents():
    model = MeasurementModel((0.1, 0.2, 0.3, 0.4), (0.01, 0.02, 0.03, 0.04))
    for policy in ("random", "bias", "adversarial"):
        err = SensorErrors(model, 4, 5, policy, np.random.default_rng(0), 4)
        s = Sensor(model, 0.1, err)
        x = np.zeros((5, 8))
        bound = np.array([0.1, 0.01, 0.2, 0.02, 0.3, 0.03, 0.4, 0.04])
        for _ in range(20):
            assert np.all(np.abs(s.observe(x)) <= bound + 1e-15)


def test_scene_files_take_a_measurement_table_and_envelopes():
    """A scene file's [measurement] table and per-agent envelope reach the Scene, the run and the
    campaign; bad values name the field."""
    from hmhs import config
    from hmhs.errors import ConfigError

    text = config.example_path("four-way").read_text()
    table = ("\n[measurement]\nposition_error = 0.25\nspeed_error = [0.05, 0.05, 0.1, 0.05]\n"
             "measurement_delay = 0.2\nactuation_delay = 0.1\nerror_policy = \"bias\"\n"
             "envelope = [-9.0, 4.0]\n")
    m = config.loads(text + table)
    sc = m.scene
    assert sc.measurement.delay_steps(sc.dt) == (2, 1)
    assert sc.speed_errors.tolist() == [0.05, 0.05, 0.1, 0.05]
    assert all(a.envelope == (-9.0, 4.0) for a in sc.agents)
    assert m.campaign_spec().measurement.policy == "bias"
    loop = m.closed_loop()
    assert loop.measured and loop.error_policy == "bias"
    r = simulate_scene(loop, m.scenario(duration=5.0))
    assert r.summary()["sensing"]["measurement_delay"] == 0.2
    with pytest.raises(ConfigError, match=r"^scene: measurement\.measurement_delay: must be a multiple"):
        config.loads(text + table.replace("measurement_delay = 0.2", "measurement_delay = 0.25"))
