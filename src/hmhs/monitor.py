"""Drivers outside the model: detect them from noisy speed readings, and the envelope to fall back on.

The guarantee of the supervisor holds for agents whose acceleration stays inside the band of some
mode, ``∪_q [β_q − d̄, β_q + d̄]`` (eq. (2)). A driver who brakes or accelerates harder leaves
the model; nothing in the estimator notices (a moving average below every threshold just selects
the lowest estimate). :class:`ModelMonitor` detects such drivers from the agent's speed readings,
allowing for the speed error bound ``ē_v``, and never flags a driver who stays in the model:

Test (per step, and over a window of ``W`` steps; ``h = dt`` resp. ``W dt``). Let ``[a_lo, a_hi]``
be the hull of the mode bands, and ``V(v, a, h)`` the exact speed after ``h`` under the constant
acceleration ``a`` with saturation (``hmhs.kinematics.advance``). By order preservation (the
comparison theorem for the scalar speed dynamics; saturation is a monotone projection) every
acceleration signal with values in ``[a_lo, a_hi]`` takes the speed ``v`` to a speed in
``[V(v, a_lo, h), V(v, a_hi, h)]``, and ``V`` is nondecreasing in ``v``. The true speeds satisfy
``|v − v̂| <= ē_v`` and lie in ``[vmin, vmax]``, so for a driver inside the model

    V(max(v̂_0 − ē_v, vmin), a_lo, h) − ē_v  <=  v̂_1  <=  V(min(v̂_0 + ē_v, vmax), a_hi, h) + ē_v.

A reading outside this interval by more than the guard band ``g`` of ``hmhs.tolerances`` is a
*violation*: no run of the model with errors inside the bounds produces it (sound: never a false
alarm). The per-step test reacts within one period to large violations; the window test sees
small sustained ones, since the allowance ``2 ē_v`` is spread over ``W dt`` instead of ``dt``.
What it may miss: an average violation of up to ``4 ē_v / (W dt)`` (the allowance ``2 ē_v``
plus the errors at the window's two ends, which can mask up to ``2 ē_v`` more; it is always seen
above that bound, and below it when the errors happen to expose it), and accelerations inside
the hull but in a gap between disjoint mode bands.

After the first violation the agent is *out of model* for the rest of the run (sticky): the
supervisor stops trusting its estimate and uses the configured physical :class:`Envelope`
instead (e.g. emergency braking and maximum acceleration, wider than every mode), which keeps
the run safe from the states where that is still possible (``hmhs.supervisor.robust``).

API for external simulators (one monitor per agent; ``batch = 1`` for a single run)::

    mon = ModelMonitor(agent_dynamics, bands=[(b - d, b + d) for b in betas], dt=0.1,
                       speed_error=0.05, window=10)
    mon.reset(1)
    for k, v in enumerate(measured_speeds):
        mon.update([v], time=k * 0.1)       # -> array([True]) at the step it first trips
    mon.violated, mon.count, mon.first_time, mon.records()
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs._jit import njit
from hmhs.errors import ModelError, StateError, field_error
from hmhs.kinematics import clip_speed, speed_slack, state_after

__all__ = ["Envelope", "ModelMonitor"]


@dataclass(frozen=True)
class Envelope:
    """Physical acceleration envelope of an agent outside its modes (m/s²), ``low < high``.

    Used instead of the estimate's band once :class:`ModelMonitor` has flagged the agent
    (e.g. ``Envelope(-8.0, 3.0)``: emergency braking, maximum acceleration).
    """

    low: float
    high: float

    def __post_init__(self) -> None:
        for name in ("low", "high"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v):
                raise field_error(ModelError, f"envelope.{name}", "must be a finite number (m/s^2)", v)
            object.__setattr__(self, name, float(v))
        if not self.low < self.high:
            raise field_error(ModelError, "envelope.high", f"must be > envelope.low = {self.low!r}",
                              self.high)

    def covers(self, low: float, high: float) -> bool:
        """Whether the envelope contains the band ``[low, high]`` (it should contain every mode)."""
        return self.low <= low and high <= self.high


class ModelMonitor:
    """Detects, from noisy speed readings, an agent whose behaviour fits no mode (module docstring).

    Parameters
    ----------
    dynamics : LongitudinalDynamics
        The agent's dynamics (its input is the acceleration: ``k1 = 1, k2 = k3 = 0`` for the
        intersection's vehicle 2).
    bands : sequence of (low, high)
        The acceleration band of every mode, ``[β_q − d̄, β_q + d̄]``.
    dt : float
        Sampling period of the readings (s).
    speed_error : float
        ``ē_v`` (m/s), the bound of the reading errors.
    window : int
        ``W``, steps of the window test (>= 1; 1 disables it beyond the per-step test).
    max_records : int
        At most this many entries are kept for :meth:`records` (the counts are always complete).

    Attributes
    ----------
    violated : (batch,) bool
        Flagged at some step so far (sticky).
    count : (batch,) int
        Number of steps whose reading failed a test.
    first_time : (batch,) float
        Time of the first violation (NaN if none).
    """

    def __init__(
        self, dynamics: Any, bands: Sequence[tuple[float, float]], dt: float, speed_error: float = 0.0,
        window: int = 1, max_records: int = 10_000,
    ) -> None:
        rows = [(float(lo), float(hi)) for lo, hi in bands]
        if not rows or any(not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi) for lo, hi in rows):
            raise field_error(ModelError, "bands",
                              "must be a non-empty list of finite (low, high), low <= high", bands)
        dt, ev = float(dt), float(speed_error)
        if not (math.isfinite(dt) and dt > 0):
            raise field_error(ModelError, "dt", "must be finite and > 0", dt)
        if not (math.isfinite(ev) and ev >= 0):
            raise field_error(ModelError, "speed_error", "must be finite and >= 0", ev)
        if isinstance(window, bool) or int(window) != window or window < 1:
            raise field_error(ModelError, "window", "must be an integer >= 1 (steps)", window)
        self.dynamics = dynamics
        self.a_lo = min(lo for lo, _ in rows)
        self.a_hi = max(hi for _, hi in rows)
        self.dt = dt
        self.speed_error = ev
        self.window = int(window)
        self.max_records = int(max_records)
        self.guard = tolerances.guard(float(dynamics.vmax), atol=tolerances.EVENT_GUARD)
        self._prm = np.array(dynamics.params, dtype=np.float64)
        self._slack = speed_slack(dynamics.vmax)
        self.reset(1)

    def reset(self, batch: int) -> None:
        """Forget the history; prepare for ``batch`` runs."""
        if isinstance(batch, bool) or int(batch) != batch or batch < 1:
            raise field_error(ModelError, "batch", "must be a positive integer", batch)
        self.batch = int(batch)
        self._history: list[np.ndarray] = []
        self.violated = np.zeros(self.batch, dtype=bool)
        self.count = np.zeros(self.batch, dtype=np.int64)
        self.first_time = np.full(self.batch, np.nan)
        self._records: list[tuple[int, float, str]] = []
        self._filled: dict[float, np.ndarray] = {}  # a bound per run, by its number (_per_run)

    def update(self, speeds: Any, time: float) -> np.ndarray:
        """Feed the speed readings ``(batch,)`` of one step; return where a violation starts now."""
        v = np.array(speeds, dtype=np.float64).reshape(-1)  # a copy: kept in the history
        if v.shape != (self.batch,):
            raise field_error(StateError, "speeds", f"must have shape ({self.batch},)", v.shape)
        if not np.isfinite(v).all():
            raise field_error(StateError, "speeds", "must be finite")
        h = self._history
        h.append(v)
        if len(h) > self.window + 1:
            h.pop(0)
        step = len(h) >= 2
        win = self.window > 1 and len(h) == self.window + 1
        bad = np.zeros((2, self.batch), dtype=np.bool_)  # the step test, the window test
        any_bad = monitor_tests(self._prm, self._slack, h[-2] if step else v, h[0], v,
                                self.speed_error, self._per_run(self.a_lo), self._per_run(self.a_hi),
                                self.dt, self.window * self.dt, self.guard, step, win, bad)
        if not any_bad:  # the common case: nothing to record, no new violation
            return bad[0]
        out = np.zeros(self.batch, dtype=bool)
        for name, b in (("step", bad[0]), ("window", bad[1])):
            for i in np.flatnonzero(b & ~out)[: max(self.max_records - len(self._records), 0)]:
                self._records.append((int(i), float(time), name))
            out |= b
        self.count += out
        new = out & ~self.violated
        self.first_time[new] = float(time)
        self.violated |= out
        return new

    def _per_run(self, a: Any) -> np.ndarray:
        """A bound as one float per run (a number for every run, or one per run)."""
        if isinstance(a, np.ndarray) and a.shape == (self.batch,) and a.dtype == np.float64:
            return a if a.flags.c_contiguous else np.ascontiguousarray(a)
        if isinstance(a, float):  # the common case: one number, the same array every step
            c = self._filled.get(a)
            if c is None or c.shape != (self.batch,):
                c = self._filled[a] = np.full(self.batch, a)
            return c
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (self.batch,)))

    def records(self) -> list[dict[str, Any]]:
        """Every failed test: ``{"episode", "time", "test"}`` (``test``: ``"step"`` or ``"window"``)."""
        return [{"episode": e, "time": round(t, 9), "test": name} for e, t, name in self._records]


@njit(cache=True)
def _reach(prm, slack, v0, a, h):
    """The speed after ``h`` from ``v0`` under the constant acceleration ``a`` (saturated):
    ``kinematics.advance``'s speed, the same operations."""
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    return state_after(k1 * a - k3, k2, clip_speed(v0, vmin, vmax, slack), vmin, vmax, h)[1]


@njit(cache=True)
def band_fits(prm, slack, v0, v1, e, a_lo, a_hi, h, guard):
    """The test of the module docstring for one run: whether the reading ``v1`` can follow the
    reading ``v0`` after ``h`` under accelerations in ``[a_lo, a_hi]``, with the speed error
    ``e`` and the guard band ``guard`` (``prm``: k1, k2, k3, vmin, vmax)."""
    vmin, vmax = prm[3], prm[4]
    low = _reach(prm, slack, min(max(v0 - e, vmin), vmax), a_lo, h)
    high = _reach(prm, slack, min(max(v0 + e, vmin), vmax), a_hi, h)
    return v1 >= low - e - guard and v1 <= high + e + guard


@njit(cache=True)
def monitor_tests(prm, slack, prev, first, v, e, a_lo, a_hi, dt, wdt, guard, step, win, bad):
    """:class:`ModelMonitor`'s two tests on one step's readings ``v`` (module docstring): the
    step test against the previous reading ``prev`` over ``dt`` (if ``step``) into ``bad[0]``,
    the window test against the reading ``first`` ``W`` steps back over ``wdt`` (if ``win``)
    into ``bad[1]``; bounds ``[a_lo, a_hi]`` per run. Returns whether some test failed."""
    any_bad = False
    for i in range(v.shape[0]):
        if step:
            b = not band_fits(prm, slack, prev[i], v[i], e, a_lo[i], a_hi[i], dt, guard)
            bad[0, i] = b
            any_bad |= b
        if win:
            b = not band_fits(prm, slack, first[i], v[i], e, a_lo[i], a_hi[i], wdt, guard)
            bad[1, i] = b
            any_bad |= b
    return any_bad
