"""Drivers outside the model: the monitor (hmhs.monitor) and the envelope fallback (issue 10)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmhs.errors import ModelError, StateError
from hmhs.examples import intersection as ix
from hmhs.measurement import ErrorSetting, MeasurementModel, SensorErrors
from hmhs.monitor import Envelope, ModelMonitor

SEED = 20261217
P = ix.IntersectionParams()
BANDS = [(b - P.d_bar, b + P.d_bar) for b in P.beta.values()]
ENVELOPE = (-3.0, 2.5)


def _monitor(ev, window=P.window_steps):
    return ModelMonitor(ix.agents(P)[1], BANDS, P.dt, speed_error=ev, window=window)


def test_envelope_and_monitor_validate():
    with pytest.raises(ModelError, match=r"^envelope.high: must be > envelope.low = 1.0 \(got 0.0\)$"):
        Envelope(1.0, 0.0)
    assert Envelope(-8, 3).covers(-1.0, 1.0)
    with pytest.raises(ModelError, match="^window: must be an integer >= 1"):
        ModelMonitor(ix.agents(P)[1], BANDS, P.dt, window=0)
    mon = _monitor(0.0)
    mon.reset(2)
    with pytest.raises(StateError, match=r"^speeds: must have shape \(2,\)"):
        mon.update([1.0], time=0.0)


def _speeds(accel, v0, dt):
    v = [np.asarray(v0, dtype=float)]
    for a in accel:
        v.append(np.clip(v[-1] + a * dt, P.vmin, P.vmax))
    return np.array(v)


@pytest.mark.parametrize("policy", ["random", "bias", "adversarial"])
def test_in_model_drivers_are_never_flagged(policy):
    rng = np.random.default_rng(SEED)
    n, steps, ev = 200, 300, 0.1
    lo, hi = min(b[0] for b in BANDS), max(b[1] for b in BANDS)
    # extremal in-model signals: bang-bang between the hull's ends, held for random times
    accel = np.where(np.cumsum(rng.random((steps, n)) < 0.1, axis=0) % 2 == 0, lo, hi)
    v = _speeds(accel, rng.uniform(3, 29, n), P.dt)
    errs = SensorErrors(MeasurementModel(0.0, ev), 2, n, policy, rng, period=2)
    mon = _monitor(ev)
    mon.reset(n)
    for k in range(steps + 1):
        mon.update(v[k] + errs.sample(k)[:, 3], time=k * P.dt)
    assert not mon.violated.any() and mon.records() == []


@pytest.mark.parametrize(("accel", "within"), [(-3.0, 0.3), (2.5, 0.3), (-1.4, 1.0), (1.4, 1.0)])
def test_out_of_model_drivers_are_caught(accel, within):
    """Braking or accelerating beyond every band is flagged, also at ē_v = 0.05 m/s."""
    n, steps, ev = 50, 60, 0.05
    rng = np.random.default_rng(SEED)
    v = _speeds(np.full((steps, n), accel), rng.uniform(10, 20, n), P.dt)
    errs = SensorErrors(MeasurementModel(0.0, ev), 2, n, "random", rng)
    mon = _monitor(ev)
    mon.reset(n)
    for k in range(steps + 1):
        mon.update(v[k] + errs.sample(k)[:, 3], time=k * P.dt)
    assert mon.violated.all()
    assert np.nanmax(mon.first_time) <= within + 1e-9
    rec = mon.records()
    assert {r["episode"] for r in rec} == set(range(n)) and rec[0]["test"] in ("step", "window")
    assert mon.count.min() >= 1


def _out_of_model_runs(monitor: bool, n=120, steps=300):
    """Vehicle 2 drives inside the model until a random time, then brakes or accelerates at a
    constant rate beyond every mode band (inside the envelope)."""
    from hmhs.campaign.episodes import EpisodeDistribution, desired_input, sample_episodes
    from hmhs.simulate import Scenario, simulate

    loop = ix.closed_loop(P)
    rng = np.random.default_rng(SEED)
    batch = sample_episodes(EpisodeDistribution(), P, n, steps, rng, loop.supervisor.capture_set(ix.Q1))
    start = rng.integers(20, 150, n)
    target = np.where(rng.random(n) < 0.5, ENVELOPE[0], ENVELOPE[1])
    beta = np.array([P.beta[q] for q in ix.MODES])
    d_model = batch.w * P.d_bar

    def dist(t, x, mode):
        k = round(t / P.dt)
        return np.where(k >= start, target - beta[mode], d_model[:, k])

    model = MeasurementModel(0.2, 0.02)
    setting = ErrorSetting(model, policy="random", seed=SEED + 2,
                           envelope=ENVELOPE if monitor else None)
    plant = dataclasses.replace(
        loop, measurement=setting,
        rule_factory=lambda: ix.MovingAverageRule(P, loop.estimator, speed_error=0.02),
    )
    sc = Scenario(initial_state=batch.initial_state, switch_times=batch.switch_times,
                  duration=steps * P.dt, desired_input=desired_input(batch, P, 0.5, P.dt),
                  disturbance=dist, seed=SEED, disturbance_bound=4.0)
    res = simulate(plant, sc)
    return res, res.sensing, start


def test_envelope_keeps_runs_safe_where_it_can():
    res, sensing, start = _out_of_model_runs(monitor=True)
    first = sensing["first_violation_time"][:, 0]
    flagged = np.isfinite(first)
    assert flagged.sum() >= 0.9 * flagged.size
    # detection within 1 s of leaving the model
    delay = first[flagged] - start[flagged] * P.dt
    assert delay.max() <= 1.0 + 1e-9
    # every episode whose box kept an admissible input at every step is collision-free
    ok = ~sensing["infeasible"]
    assert ok.sum() >= 40
    assert not np.any(res.collision[ok])
    # without the envelope (flags recorded, no fallback) the same drivers collide in some of
    # those same episodes
    res0, _, _ = _out_of_model_runs(monitor=False)
    assert res0.collision[ok].sum() > 0
