"""The noise-aware controller's compiled parts decide exactly as the NumPy code they replaced.

Two kinds of evidence:

- kernel against reference: the monitor's tests (``hmhs.monitor.monitor_tests``) and the
  consistent-state filter step (``hmhs.measurement.consistent_box_kernel``) against verbatim
  copies of the NumPy code they replaced (below), on many seeded random inputs, exact equality
  of every output (violations, counts, records; boxes, inconsistency flags, decisions);
- whole controllers against recorded digests: the SUMO measured controller on real SUMO
  episodes under three error settings, and the online ``SceneController`` with a measurement
  model on two scenes, every output of every step hashed (``tests.golden_master.digest``); the
  digests were recorded with the NumPy code, and compare only in the golden master's recorded
  environment (float results are bit-exact for the same library builds).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json

import numpy as np
import pytest

from hmhs.kinematics import LongitudinalDynamics, advance
from hmhs.measurement import MeasurementModel
from hmhs.monitor import ModelMonitor
from hmhs.supervisor.robust import SceneMeasuredController
from tests import golden_master as gm


# --------------------------------------------------------------------------- reference copies
class ReferenceMonitor(ModelMonitor):
    """``ModelMonitor.update`` as it was in NumPy (the reference of ``monitor_tests``)."""

    def _fits(self, v0, v1, h):
        dyn, e = self.dynamics, self.speed_error
        n = v0.shape[0]
        t = np.full(n, h)
        low = advance(dyn, np.zeros(n), np.clip(v0 - e, dyn.vmin, dyn.vmax), np.full(n, self.a_lo), t)[1]
        high = advance(dyn, np.zeros(n), np.clip(v0 + e, dyn.vmin, dyn.vmax), np.full(n, self.a_hi), t)[1]
        return (v1 >= low - e - self.guard) & (v1 <= high + e + self.guard)

    def update(self, speeds, time):
        v = np.asarray(speeds, dtype=float).reshape(-1)
        self._history.append(v.copy())
        if len(self._history) > self.window + 1:
            self._history.pop(0)
        bad = np.zeros(self.batch, dtype=bool)
        tests = []
        if len(self._history) >= 2:
            tests.append(("step", ~self._fits(self._history[-2], v, self.dt)))
        if self.window > 1 and len(self._history) == self.window + 1:
            tests.append(("window", ~self._fits(self._history[0], v, self.window * self.dt)))
        for name, b in tests:
            for i in np.flatnonzero(b & ~bad)[: max(self.max_records - len(self._records), 0)]:
                self._records.append((int(i), float(time), name))
            bad |= b
        self.count += bad
        new = bad & ~self.violated
        self.first_time[new] = float(time)
        self.violated |= bad
        return new


class ReferenceFilter(SceneMeasuredController):
    """``SceneMeasuredController.observe`` as it was in NumPy (the reference of
    ``consistent_box_kernel``)."""

    def _propagate(self, lo, hi, u, bounds):
        from hmhs.measurement import propagate_box

        u = np.asarray(u, dtype=float).reshape(-1, self.batch)
        b = np.asarray(bounds, dtype=float).reshape(-1, self.batch, self.n_agents, 2)
        ilo = np.concatenate([u[..., None], b[..., 0]], axis=-1)
        ihi = np.concatenate([u[..., None], b[..., 1]], axis=-1)
        return propagate_box(lo, hi, self.dynamics, ilo, ihi, self.dt)

    def _over_queue(self, lo, hi, bounds):
        return self._propagate(lo, hi, self._queue, np.broadcast_to(bounds, (self.a, *bounds.shape)))

    def observe(self, reading, time_index=None, *, field="reading"):
        from hmhs.measurement import measurement_box

        y = np.asarray(reading, dtype=float)
        j = max(self.k - self.m, 0) if time_index is None else int(time_index)
        self.fresh = self.k == 0 or j > self._last_index
        self._last_index = j
        self.reading = y
        if not self.use_robust:
            return y
        was = self.flagged()
        if self.fresh:
            for i, mon in enumerate(self.monitors):
                mon.update(y[:, 3 + 2 * i], time=j * self.dt)
        flagged = self.flagged()
        fb = self._fallback(flagged)
        lo, hi = measurement_box(y, self.e_p, self.e_v, self.dynamics)
        lag = self.k - j
        if lag:
            bounds = np.array(self._bounds[len(self._bounds) - lag:])
            bounds[:, fb] = self.envelope_rows[np.nonzero(fb)[1]]
            lo, hi = self._propagate(lo, hi, self._inputs[len(self._inputs) - lag:], bounds)
        if self.lo is not None:
            plo, phi = self._propagate(self.lo, self.hi, self._inputs[-1], self._bounds[-1])
            nlo, nhi = np.maximum(lo, plo), np.minimum(hi, phi)
            touch = nlo > nhi
            nlo[touch] = nhi[touch] = np.clip(nlo, plo, phi)[touch]
            for c in range(self.n_agents + 1):
                sl = slice(2 * c, 2 * c + 2)
                gap = np.maximum(lo[:, sl] - phi[:, sl], plo[:, sl] - hi[:, sl])
                bad = np.any(gap > 1e-6 * (1 + np.abs(phi[:, sl])), axis=1)
                if c == 0:
                    self.ego_inconsistent |= bad
                    restart = bad
                else:
                    self.inconsistent[:, c - 1] |= bad
                    restart = bad | (fb[:, c - 1] & ~self._fallback(was)[:, c - 1])
                nlo[restart, sl] = lo[restart, sl]
                nhi[restart, sl] = hi[restart, sl]
            lo, hi = nlo, nhi
        self.lo, self.hi = lo, np.maximum(hi, lo)
        return y

    def reset(self, batch):
        super().reset(batch)
        self.monitors = [ReferenceMonitor(m.dynamics, [(m.a_lo, m.a_hi)], m.dt, m.speed_error,
                                          m.window) for m in self.monitors]
        for m in self.monitors:
            m.reset(batch)


# --------------------------------------------------------------------------- kernel vs reference
def _speeds(rng, dyn, bands, ev, batch, steps):
    """Speed readings of runs inside the bands' hull (saturated), errors within ``ev``, and a few
    jumps of 1 m/s (violations); some runs stand at a speed limit."""
    lo, hi = min(b[0] for b in bands), max(b[1] for b in bands)
    v = rng.uniform(dyn.vmin, dyn.vmax, batch)
    out = []
    for _ in range(steps):
        v = np.clip(v + 0.1 * rng.uniform(lo + 0.25, hi - 0.25, batch), dyn.vmin, dyn.vmax)
        v = v + (rng.random(batch) < 0.005) * rng.choice([-1.0, 1.0], batch)
        v = np.clip(v, dyn.vmin, dyn.vmax)
        out.append(v + rng.uniform(-ev, ev, batch))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_monitor_kernel_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    dyn = LongitudinalDynamics(vmin=float(rng.choice([0.0, 2.0])), vmax=float(rng.uniform(15, 30)),
                               k2=float(rng.choice([0.0, 0.0002])), k3=float(rng.choice([0.0, 0.05])))
    bands = [(-3.0, -1.5), (-0.5, 0.5), (1.0, 2.5)][: 1 + seed % 3]
    batch, steps = 200, 80
    seen = [0, 0]
    for window in (1, 2, 5):
        ev = float(rng.choice([0.0, 0.05, 0.2]))
        new, ref = (cls(dyn, bands, 0.1, speed_error=ev, window=window, max_records=500)
                    for cls in (ModelMonitor, ReferenceMonitor))
        new.reset(batch)
        ref.reset(batch)
        checked = 0
        for k, v in enumerate(_speeds(rng, dyn, bands, ev, batch, steps)):
            if seed % 2:  # per-run bounds (the SUMO monitor's estimate-aware test)
                h_lo, h_hi = min(b[0] for b in bands), max(b[1] for b in bands)
                new.a_lo = ref.a_lo = h_lo + rng.uniform(-0.3, 0.3, batch)
                new.a_hi = ref.a_hi = h_hi + rng.uniform(-0.3, 0.3, batch)
            a, b = new.update(v, k * 0.1), ref.update(v, k * 0.1)
            assert np.array_equal(a, b)
            checked += int(b.sum())
        assert np.array_equal(new.violated, ref.violated)
        assert np.array_equal(new.count, ref.count)
        assert np.array_equal(new.first_time, ref.first_time, equal_nan=True)
        assert new.records() == ref.records()
        seen[0] += checked
        seen[1] += int((~ref.violated).sum())
    assert seen[0] > 0 and seen[1] > 0  # both outcomes exercised


def _random_scene(rng, n_agents):
    from hmhs.scene import Agent, ConflictZone, Mode, Scene

    car = LongitudinalDynamics(vmin=0.0, vmax=30.0)
    agents = []
    for i in range(n_agents):
        lo = float(rng.uniform(40, 80))
        agents.append(Agent(f"a{i}", car, modes=(Mode("go", 1.0), Mode("stop", -1.0)), d_bar=0.3,
                            zones=(ConflictZone(ego=(60.0 + 15 * i, 70.0 + 15 * i), agent=(lo, lo + 8)),),
                            envelope=(-5.0, 3.0) if i % 2 == 0 else None))
    return Scene(ego=car, u_bounds=(-3.0, 2.0), agents=tuple(agents), dt=0.1)


@pytest.mark.parametrize("seed", range(6))
def test_filter_kernel_equals_numpy(seed):
    """Boxes, flags and decisions of the compiled filter step against the NumPy one, step by step,
    with delays, envelopes, flags (readings that jump) and inconsistent boxes."""
    rng = np.random.default_rng(100 + seed)
    n_agents, batch, steps = 1 + seed % 3, 64, 60
    scene = _random_scene(rng, n_agents)
    m_steps, a_steps = int(rng.integers(0, 4)), int(rng.integers(0, 3))
    model = MeasurementModel(float(rng.choice([0.0, 0.25, 1.0])), float(rng.choice([0.0, 0.05, 0.1])),
                             m_steps * 0.1, a_steps * 0.1)
    args = (scene.supervisor(), model, [a.bands for a in scene.agents],
            [a.envelope for a in scene.agents])
    new = SceneMeasuredController(*args, window_steps=3)
    ref = ReferenceFilter(*args, window_steps=3)
    new.margins = ref.margins = bool(seed % 2)
    new.reset(batch)
    ref.reset(batch)
    x = np.column_stack([np.column_stack([rng.uniform(0, 40, batch), rng.uniform(0, 25, batch)])
                         for _ in range(n_agents + 1)])
    err = np.tile([model.position_error, model.speed_error], n_agents + 1)
    idx = np.zeros((batch, n_agents), dtype=np.int64)
    flags = incons = 0
    for _ in range(steps):
        x[:, 0::2] += 0.1 * x[:, 1::2]
        x[:, 1::2] = np.clip(x[:, 1::2] + rng.normal(0, 0.2, x[:, 1::2].shape), 0.0, 30.0)
        y = x + rng.uniform(-1, 1, x.shape) * err
        jump = rng.random(x.shape) < 0.01  # readings off their bounds: flags, inconsistent boxes
        y[jump] += rng.normal(0, 3, int(jump.sum()))
        y[:, 1::2] = np.clip(y[:, 1::2], 0.0, 30.0)
        ud = rng.uniform(-3.0, 2.0, batch)
        new.observe(y)
        ref.observe(y)
        for name in ("lo", "hi", "inconsistent", "ego_inconsistent", "fresh"):
            assert np.array_equal(getattr(new, name), getattr(ref, name)), name
        assert np.array_equal(new.flagged(), ref.flagged())
        un, on = new.decide_batch(idx, None, ud)
        ur, orf = ref.decide_batch(idx, None, ud)
        assert np.array_equal(un, ur) and np.array_equal(on, orf)
        assert np.array_equal(new.last_margin, ref.last_margin, equal_nan=True)
        flags, incons = int(ref.flagged().sum()), int(ref.inconsistent.sum())
    assert np.array_equal(new.initial_infeasible, ref.initial_infeasible)
    assert new.violations() == ref.violations()
    if model.position_error or model.speed_error:
        assert flags > 0 and incons > 0  # the flag and restart paths ran


def test_filter_kernel_rejects_what_measurement_box_rejects():
    from hmhs.errors import StateError

    rng = np.random.default_rng(0)
    scene = _random_scene(rng, 2)
    ctl = SceneMeasuredController(scene.supervisor(), MeasurementModel(0.25, 0.05),
                                  [a.bands for a in scene.agents], window_steps=2)
    ctl.reset(2)
    y = np.tile([10.0, 5.0], (2, 3))
    ctl.observe(y)
    ctl.decide_batch(np.zeros((2, 2), dtype=np.int64), None, np.zeros(2))
    y2 = y.copy()
    y2[1, 3] = 31.0  # a speed farther than its error from [vmin, vmax]
    with pytest.raises(StateError, match=r"reading\[:, 3\]"):
        ctl.observe(y2)
    y2[1, 3] = np.nan
    with pytest.raises(StateError, match="finite"):
        ctl.observe(y2)


# --------------------------------------------------------------------------- whole controllers
def _steps_digest(steps):
    return gm.digest([[[sorted(q) for q in v] if k == "estimate" else v
                       for k, v in s._asdict().items()] for s in steps])


class _Tap:
    """A controller that keeps every step's result of the one it wraps."""

    def __init__(self, inner):
        self.inner, self.steps = inner, []

    def reset(self):
        self.inner.reset()

    def step(self, x, ud):
        s = self.inner.step(x, ud)
        self.steps.append(s)
        return s


#: SUMO settings of the digest (random; bias with delays; adversarial with delays)
SUMO_SETTINGS = (
    ("random", MeasurementModel(0.25, 0.05)),
    ("bias", MeasurementModel(0.25, 0.05, 0.2, 0.1)),
    ("adversarial", MeasurementModel(0.5, 0.1, 0.3, 0.3)),
)


def sumo_digests(episodes: int = 4) -> dict[str, str]:
    """Every output of every step of the SUMO measured controllers (``hmhs``, ``unaware``) on
    ``episodes`` seeded SUMO episodes per setting, and their counters at each episode's end."""
    from hmhs.integrations.sumo import measured
    from hmhs.integrations.sumo.episode import SumoSession, sample_episode
    from hmhs.integrations.sumo.supervision import fourway_setup
    from hmhs.measurement import ErrorSetting

    setup = fourway_setup(0.1)
    session = SumoSession(dt=setup.dt, zones_end=setup.zones_end)
    rng = np.random.default_rng(7)
    eps = [sample_episode(rng, setup.speed_factors) for _ in range(episodes)]
    out = {}
    for label, model in SUMO_SETTINGS:
        setting = ErrorSetting(model, policy=label, seed=3)
        for kind in ("hmhs", "unaware"):
            parts = []
            for ep in eps:
                ctl = measured.controller(setup, kind, setting)
                tap = _Tap(ctl)
                meas = measured.sensor(setting, setup, measured.episode_error_seed(setting, ep.seed))
                rec = session.run(ep, tap, setup.driver, measure=meas)
                counters = {k: getattr(ctl, k) for k in (
                    "reanchored", "held", "clamp_steps", "overshoot_steps", "capped", "gap_exceeded",
                    "max_delta", "keep_clear_steps", "guard_steps", "ego_inconsistent",
                    "initial_infeasible")}
                parts.append([_steps_digest(tap.steps), gm.digest(rec.u), gm.digest(rec.x), counters])
            out[f"sumo.{label}.{kind}"] = gm.digest(parts)
    return out


def online_digests(steps: int = 150) -> dict[str, str]:
    """Every output of the online ``SceneController`` with a measurement model (batch 1: the
    margin path) on the two-vehicle intersection and the four-way scene, readings of a seeded
    drive with errors inside and outside their bounds."""
    from hmhs.examples import four_way
    from hmhs.examples import intersection as ix
    from hmhs.simulate import two_vehicle_scene

    out = {}
    scenes = {"two-vehicle": two_vehicle_scene(ix.closed_loop(ix.IntersectionParams())),
              "four-way": four_way.scene()}
    for name, scene in scenes.items():
        for m in (MeasurementModel(0.25, 0.05), MeasurementModel(0.5, 0.1, 0.2, 0.1)):
            agents = tuple(dataclasses.replace(a, envelope=a.envelope or (-8.0, 4.0)) for a in scene.agents)
            sc = dataclasses.replace(scene, measurement=m, agents=agents)
            rng = np.random.default_rng(11)
            ctl = sc.controller()
            lo = np.array([0.0 if i % 2 == 0 else 5.0 for i in range(sc.state_dim)])
            x = lo + rng.uniform(0, 10, sc.state_dim)
            res = []
            dyn = [sc.ego, *(a.dynamics for a in sc.agents)]
            vmin = np.array([d.vmin for d in dyn])
            vmax = np.array([d.vmax for d in dyn])
            for k in range(steps):
                x[0::2] += 0.1 * x[1::2]
                x[1::2] = np.clip(x[1::2] + rng.normal(0, 0.3, len(dyn)), vmin, vmax)
                err = np.tile([m.position_error, m.speed_error], len(dyn))
                y = x + rng.uniform(-1, 1, x.shape) * err * (3.0 if k % 37 == 36 else 1.0)
                y[1::2] = np.clip(y[1::2], vmin, vmax)
                ud = float(rng.uniform(*sc.u_bounds))
                s = ctl.step(y, ud)
                res.append([s.u, s.overridden, [sorted(q) for q in s.estimate], s.in_capture, s.margin,
                            ctl.model_violations])
            res.append(ctl.violations())
            out[f"online.{name}.{m.measurement_delay}"] = gm.digest(res)
    return out


#: recorded with the NumPy code (before the kernels): ``python -m tests.test_noise_kernels``
RECORDED: dict[str, str] = {
    "online.four-way.0.0":
        "f1332335cab074b46790b941569b10d3a2e1ef0754811e5fb5f7a64f190a3e3e",
    "online.four-way.0.2":
        "67cd2545a5f3364f667d75a9c2b94e40a5dc9effa41f6f32307beed3a36330be",
    "online.two-vehicle.0.0":
        "43ec9b20a7be752d12f0719db54a54c4db320b115f12aaca083459a1ea0116a5",
    "online.two-vehicle.0.2":
        "960cb54a01333eb78b95758bcb045e1110388d48a276eede270366c39eb9c4b9",
    "sumo.adversarial.hmhs":
        "aaedca294bfe071f66c3c7b2063908992bcd177db3cc95a55e2bd6865e0fac4e",
    "sumo.adversarial.unaware":
        "0547ed86c916de96f60446a4519f3abe27a87fe95ac4dd5cde8ab06314121ae5",
    "sumo.bias.hmhs":
        "667f6358da78ee059158a26bc60aa06583e43b9f106730151796984dc4e3dce3",
    "sumo.bias.unaware":
        "ee3ca2d5e873487a279afc7664f75db545f33da4e73f6d07867d7722df0d3207",
    "sumo.random.hmhs":
        "f08490cc403b99ae387cb6ccd1334c9526ddadbb53350040494a55e95f5531b6",
    "sumo.random.unaware":
        "17f05900e8dbada7bb9a53c0f3e61dd66f4b609096c0399663689e38260b9060",
}


def _same_environment():
    stored = json.loads(gm.GOLDEN.read_text(encoding="utf-8"))["environment"]
    now = gm.environment()
    if any(now.get(k) != v for k, v in stored.items()):
        pytest.skip("digests recorded with other library builds")


def test_online_controller_equals_recorded():
    _same_environment()
    now = online_digests()
    assert now == {k: v for k, v in RECORDED.items() if k.startswith("online.")}


@pytest.mark.skipif(importlib.util.find_spec("libsumo") is None, reason="needs libsumo (sumo extra)")
def test_sumo_measured_controller_equals_recorded():
    _same_environment()
    now = sumo_digests()
    assert now == {k: v for k, v in RECORDED.items() if k.startswith("sumo.")}


if __name__ == "__main__":  # print the digests of the code on the path (to record them)
    print(json.dumps({**online_digests(), **sumo_digests()}, indent=1, sort_keys=True))


@pytest.mark.skipif(importlib.util.find_spec("sumolib") is None, reason="needs sumolib (sumo extra)")
def test_sumo_measured_step_rejects_bad_readings_naming_the_entry():
    from hmhs.errors import StateError
    from hmhs.integrations.sumo.measured import MeasuredFallbackController
    from hmhs.integrations.sumo.supervision import fourway_setup

    s = fourway_setup()
    ctl = MeasuredFallbackController(s.scene, MeasurementModel(0.25, 0.05),
                                     [c.envelope for c in s.calibration], s.ego_vmax, s.gap)
    x = np.array([150.0, 10.0, 150.0, 8.0, 150.0, 8.0, 150.0, 8.0])
    ctl.step(x, 1.0)
    bad = x.copy()
    bad[5] = 99.0  # a foe's speed far above its range
    with pytest.raises(StateError, match=r"x_measured\[:, 5\]"):
        ctl.step(bad, 1.0)
    bad[5] = np.nan
    with pytest.raises(StateError, match="x_measured: must be finite"):
        ctl.step(bad, 1.0)
    with pytest.raises(StateError, match="u_desired"):
        ctl.step(x, 99.0)
    # a foe that brakes harder than every mode is flagged, and the failed test is listed
    ctl.reset()
    y = x.copy()
    for k in range(12):
        r = ctl.step(y, 0.0)
        y[0::2] += 0.1 * y[1::2]
        y[5] = max(y[5] - (1.0 if k > 5 else 0.0), 0.0)  # -10 m/s² from the seventh step on
    assert r.flags.tolist() == [False, True, False]
    assert {v["agent"] for v in ctl.violations()} == {1}


@pytest.mark.skipif(importlib.util.find_spec("sumolib") is None, reason="needs sumolib (sumo extra)")
@pytest.mark.parametrize("seed", range(3))
def test_sumo_step_keeps_the_online_filters_box(seed):
    """Property by property, the compiled SUMO step against the online controller's filter
    (``SceneMeasuredController``) fed the same readings and the inputs the SUMO step applied:
    the same consistent box at every step, the same inconsistency and model flags, the same
    estimates' bounds (a drive inside the modes, the ego moving: ``Δ = 0``)."""
    from hmhs.integrations.sumo.measured import MeasuredFallbackController
    from hmhs.integrations.sumo.supervision import MODES, fourway_setup

    s = fourway_setup()
    model = MeasurementModel(0.25, 0.05, 0.2, 0.0)
    envs = [c.envelope for c in s.calibration]
    sumo = MeasuredFallbackController(s.scene, model, envs, s.ego_vmax, s.gap)
    sup = s.scene.supervisor()
    bands = [[(m.beta - a.d_bar, m.beta + a.d_bar) for m in a.modes if m.name in MODES]
             for a in s.scene.agents]
    applied = {}

    class Dictated(SceneMeasuredController):  # decides what the SUMO step decided
        def decide_boxes(self, bounds, lo, hi, ud):
            u = np.array([applied["u"]])
            return u, np.array([False]), np.array([True]), np.array([0.0])

    online = Dictated(sup, model, bands, [tuple(e) for e in envs], window_steps=5)
    online.reset(1)
    rng = np.random.default_rng(seed)
    x = np.array([150.0, 12.0, 150.0, 8.0, 160.0, 6.0, 155.0, 7.0])
    err = np.tile([0.25, 0.05], 4)
    history = [x.copy()] * 3
    for _ in range(80):
        y = history[-3] + rng.uniform(-1, 1, 8) * err  # the reading of two steps ago
        y[1::2] = np.maximum(y[1::2], 0.0)
        r = sumo.step(y, float(rng.uniform(-1.0, 1.0)))
        applied["u"] = r.u
        online.observe(y[None, :])
        rows = sup.estimate_index(r.estimate)[None, :]
        online.decide_batch(rows, None, np.array([r.u]))
        assert np.array_equal(sumo.box[0], online.lo[0]) and np.array_equal(sumo.box[1], online.hi[0])
        assert sumo.ego_inconsistent == bool(online.ego_inconsistent[0])
        assert r.flags.tolist() == online.flagged()[0].tolist() == [False] * 3
        assert r.delta == 0.0
        x[0::2] += 0.1 * x[1::2] + 0.005 * r.u
        x[1] = min(max(x[1] + 0.1 * r.u, 1.0), 20.0)
        x[3::2] = np.clip(x[3::2] + rng.uniform(-0.05, 0.05, 3), 1.0, 12.0)
        history.append(x.copy())
