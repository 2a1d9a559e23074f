"""Measurement model: bounded sensing errors and delays, and the set of states they leave.

The guarantee of the supervisor (eq. (3)-(4), Prop. 15) assumes the state is measured exactly.
Real sensing reads every vehicle ``i`` (the controlled one, index 0, included) as
``p̂_i = p_i + e_p``, ``v̂_i = v_i + e_v`` with ``|e_p| <= ē_p,i``, ``|e_v| <= ē_v,i``, some
``m`` sampling periods late (measurement delay ``m dt``), and the controlled vehicle's actuator
applies an input ``a`` periods after it was decided (actuation delay ``a dt``). This module holds

- :class:`MeasurementModel`: the frozen, validated bounds and delays;
- :class:`SensorErrors`: error sequences for simulation, always inside the bounds (``random``,
  a constant ``bias``, and ``adversarial`` errors chosen to fool the estimators);
- :class:`Sensor`: the noisy, delayed reading of a simulated true state;
- :func:`measurement_box` and :func:`propagate_box`: the box of true states consistent with one
  reading, and its image after some sampling periods under the extremal dynamics.

Why boxes suffice (order preservation). Each vehicle's longitudinal dynamics ``ṗ = v``,
``v̇ = k1 u − k2 v² − k3`` saturated to ``[vmin, vmax]`` (eq. (1)-(2)) is a cooperative system in
``(p, v)``: ``ṗ`` increases with ``v`` and ``v̇`` depends on ``v`` only, so by the comparison
theorem its flow is order preserving in the initial state (componentwise order) and in the input
(``k1 > 0``). Hence the states reachable after time ``t`` from a box ``[lo, hi]`` under inputs in
``[u_lo, u_hi]`` lie in the box ``[φ_t(lo, u_lo), φ_t(hi, u_hi)]`` (the lower corner under the
lowest input, the upper under the highest). For the controlled vehicle the inputs of the
propagation are known (they were applied, or are in the actuator's queue), so ``u_lo = u_hi = u``;
for a hidden-mode agent they are the acceleration bounds of its current estimate (the range of
``Reach(q̂)``, Lemma 1) or of its configured envelope (:mod:`hmhs.monitor`).

Readings and the physical speed range. A true speed lies in ``[vmin, vmax]``; a reading within
``ē_v`` (plus the speed slack of ``hmhs.tolerances``) of that range is accepted and its box is
clipped onto the range; a reading farther out cannot come from a sensor that meets the model and
raises :class:`hmhs.errors.StateError` naming the column.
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
from hmhs.kinematics import state_after

__all__ = [
    "ERROR_POLICIES",
    "ErrorSetting",
    "MeasurementModel",
    "Sensor",
    "SensorErrors",
    "measurement_box",
    "propagate_box",
    "setting_from_options",
]

#: Error sequences :class:`SensorErrors` can produce (all within the bounds).
ERROR_POLICIES: tuple[str, ...] = ("random", "bias", "adversarial")


def _bounds(name: str, value: Any) -> tuple[float, ...]:
    if isinstance(value, bool):
        raise field_error(ModelError, name, "must be a number >= 0 or a list of them", value)
    vals = (value,) if isinstance(value, (int, float, np.floating, np.integer)) else value
    try:
        out = tuple(float(v) for v in vals)
    except (TypeError, ValueError):
        raise field_error(ModelError, name, "must be a number >= 0 or a list of them", value) from None
    if not out:
        raise field_error(ModelError, name, "must not be empty", value)
    for i, v in enumerate(out):
        if not (math.isfinite(v) and v >= 0):
            where = name if len(out) == 1 else f"{name}[{i}]"
            raise field_error(ModelError, where, "must be finite and >= 0", v)
    return out


def _delay(name: str, value: Any) -> float:
    if isinstance(value, bool):
        raise field_error(ModelError, name, "must be a number of seconds >= 0", value)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise field_error(ModelError, name, "must be a number of seconds >= 0", value) from None
    if not (math.isfinite(x) and x >= 0):
        raise field_error(ModelError, name, "must be finite and >= 0 (seconds)", x)
    return x


@dataclass(frozen=True)
class MeasurementModel:
    """Bounds on the sensing errors of every vehicle, and the two delays (frozen, validated).

    Parameters
    ----------
    position_error : float or sequence of float
        ``ē_p`` (m) per vehicle, the controlled one first; one number applies to every vehicle.
    speed_error : float or sequence of float
        ``ē_v`` (m/s), same convention.
    measurement_delay : float
        Seconds between a state and its reading, a multiple of ``dt`` (checked by
        :meth:`delay_steps`).
    actuation_delay : float
        Seconds between a decision and its application to the controlled vehicle, a multiple of
        ``dt``.

    Raises
    ------
    ModelError
        A negative or non-finite bound or delay (one line, naming the field).

    Examples
    --------
    >>> m = MeasurementModel(position_error=0.1, speed_error=0.01, measurement_delay=0.2)
    >>> m.errors(2)
    (array([0.1, 0.1]), array([0.01, 0.01]))
    >>> m.delay_steps(0.1)
    (2, 0)
    """

    position_error: float | tuple[float, ...] = 0.0
    speed_error: float | tuple[float, ...] = 0.0
    measurement_delay: float = 0.0
    actuation_delay: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_error", "speed_error"):
            b = _bounds(name, getattr(self, name))
            object.__setattr__(self, name, b[0] if len(b) == 1 else b)
        for name in ("measurement_delay", "actuation_delay"):
            object.__setattr__(self, name, _delay(name, getattr(self, name)))

    @property
    def exact(self) -> bool:
        """No error and no delay: the supervisor and estimators behave exactly as without a model."""
        ep, ev = _bounds("position_error", self.position_error), _bounds("speed_error", self.speed_error)
        return not any(ep) and not any(ev) and self.measurement_delay == 0 and self.actuation_delay == 0

    def errors(self, vehicles: int) -> tuple[np.ndarray, np.ndarray]:
        """``(ē_p, ē_v)`` as arrays of length ``vehicles`` (controlled vehicle first)."""
        out = []
        for name in ("position_error", "speed_error"):
            b = _bounds(name, getattr(self, name))
            if len(b) == 1:
                b = b * vehicles
            if len(b) != vehicles:
                raise field_error(
                    ModelError, name, f"must hold 1 or {vehicles} bounds (one per vehicle)", len(b)
                )
            out.append(np.array(b, dtype=float))
        return out[0], out[1]

    def delay_steps(self, dt: float) -> tuple[int, int]:
        """``(m, a)``: the measurement and actuation delays in sampling periods.

        Raises
        ------
        ModelError
            A delay that is not an integer multiple of ``dt``.
        """
        out = []
        for name in ("measurement_delay", "actuation_delay"):
            value = getattr(self, name)
            if value == 0:
                out.append(0)
                continue
            n = tolerances.steps_of(value, float(dt))
            if n is None:
                raise field_error(ModelError, name, f"must be a multiple of dt = {dt!r} (seconds)", value)
            out.append(n)
        return out[0], out[1]

    def scaled(self, position_error: float, speed_error: float) -> MeasurementModel:
        """The same delays with one position and one speed bound for every vehicle."""
        return MeasurementModel(position_error, speed_error, self.measurement_delay, self.actuation_delay)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (recorded with results)."""

        def plain(v: float | tuple[float, ...]) -> float | list[float]:
            return list(v) if isinstance(v, tuple) else float(v)

        return {
            "position_error": plain(self.position_error),
            "speed_error": plain(self.speed_error),
            "measurement_delay": self.measurement_delay,
            "actuation_delay": self.actuation_delay,
        }


# ----------------------------------------------------------------------------------------------
# boxes of consistent states
# ----------------------------------------------------------------------------------------------


def measurement_box(
    reading: np.ndarray, e_p: np.ndarray, e_v: np.ndarray, dynamics: Sequence[Any], field: str = "reading"
) -> tuple[np.ndarray, np.ndarray]:
    """The box of true states consistent with one reading: ``reading ± ē``, speeds clipped.

    Parameters
    ----------
    reading : (batch, 2V) array
        ``(p0, v0, p1, v1, ...)`` as read (the controlled vehicle first).
    e_p, e_v : (V,) arrays
        Error bounds per vehicle.
    dynamics : sequence of V ``LongitudinalDynamics``
        Speed ranges ``[vmin, vmax]`` per vehicle.

    Returns
    -------
    (lo, hi) : (batch, 2V) arrays

    Raises
    ------
    StateError
        Wrong shape, a non-finite entry, or a speed reading farther than ``ē_v`` (plus the speed
        slack) from ``[vmin, vmax]``.
    """
    y = np.asarray(reading, dtype=float)
    nv = len(dynamics)
    if y.ndim != 2 or y.shape[1] != 2 * nv:
        raise field_error(StateError, field, f"must have shape (batch, {2 * nv})", y.shape)
    if not np.all(np.isfinite(y)):
        raise field_error(StateError, field, "must be finite")
    err = np.empty(2 * nv)
    err[0::2], err[1::2] = e_p, e_v
    lo, hi = y - err, y + err
    for i, dyn in enumerate(dynamics):
        col = 2 * i + 1
        slack = tolerances.POSITION_ATOL + tolerances.REL_TOL * abs(dyn.vmax)
        bad = (hi[:, col] < dyn.vmin - slack) | (lo[:, col] > dyn.vmax + slack)
        if np.any(bad):
            raise field_error(
                StateError, f"{field}[:, {col}]",
                f"speed reading must lie within the speed error {e_v[i]!r} of [vmin, vmax] = "
                f"[{dyn.vmin!r}, {dyn.vmax!r}]", float(y[bad, col][0]),
            )
        lo[:, col] = np.clip(lo[:, col], dyn.vmin, dyn.vmax)
        hi[:, col] = np.clip(hi[:, col], dyn.vmin, dyn.vmax)
    return lo, hi


@njit(cache=True)
def _propagate_kernel(prm, lo, hi, ulo, uhi, dt, out_lo, out_hi):
    """Advance the corners of every box over ``S`` periods (``ulo``/``uhi``: ``(S, n, V)``)."""
    n, nv = lo.shape[0], prm.shape[0]
    for i in range(n):
        for j in range(nv):
            k1, k2, k3, vmin, vmax = prm[j, 0], prm[j, 1], prm[j, 2], prm[j, 3], prm[j, 4]
            c = 2 * j
            pl, vl, ph, vh = lo[i, c], lo[i, c + 1], hi[i, c], hi[i, c + 1]
            for s in range(ulo.shape[0]):
                dp, vl2 = state_after(k1 * ulo[s, i, j] - k3, k2, vl, vmin, vmax, dt)
                pl, vl = pl + dp, vl2
                dp, vh2 = state_after(k1 * uhi[s, i, j] - k3, k2, vh, vmin, vmax, dt)
                ph, vh = ph + dp, vh2
            out_lo[i, c], out_lo[i, c + 1] = pl, vl
            out_hi[i, c], out_hi[i, c + 1] = max(ph, pl), max(vh, vl)


@njit(cache=True)
def advance_box_row(prm, lo, hi, i, u, bounds, s0, s1, fb, env, dt, out_lo, out_hi):
    """Row ``i`` of ``[lo, hi]`` over the periods ``s0..s1-1``: the ego (vehicle 0) under its
    inputs ``u[s, i]``, agent ``a`` under ``bounds[s, i, a]`` (``env[a]`` where ``fb[i, a]``),
    exactly as :func:`_propagate_kernel` (the lower corner under the low bound, the upper under
    the high one, ``hi >= lo`` kept against rounding)."""
    for j in range(prm.shape[0]):
        k1, k2, k3, vmin, vmax = prm[j, 0], prm[j, 1], prm[j, 2], prm[j, 3], prm[j, 4]
        c = 2 * j
        pl, vl, ph, vh = lo[i, c], lo[i, c + 1], hi[i, c], hi[i, c + 1]
        for s in range(s0, s1):
            if j == 0:
                ul = uh = u[s, i]
            elif fb[i, j - 1]:
                ul, uh = env[j - 1, 0], env[j - 1, 1]
            else:
                ul, uh = bounds[s, i, j - 1, 0], bounds[s, i, j - 1, 1]
            dp, vl2 = state_after(k1 * ul - k3, k2, vl, vmin, vmax, dt)
            pl, vl = pl + dp, vl2
            dp, vh2 = state_after(k1 * uh - k3, k2, vh, vmin, vmax, dt)
            ph, vh = ph + dp, vh2
        out_lo[i, c], out_lo[i, c + 1] = pl, vl
        out_hi[i, c], out_hi[i, c + 1] = max(ph, pl), max(vh, vl)


@njit(cache=True)
def reading_in_range(prm, y, err, slack):
    """Whether every reading ``y (n, 2V)`` is finite and every speed lies within its error
    ``err`` plus ``slack`` of ``[vmin, vmax]`` (:func:`measurement_box`'s test; ``prm``: k1, k2,
    k3, vmin, vmax per vehicle)."""
    for i in range(y.shape[0]):
        for c in range(y.shape[1]):
            if not math.isfinite(y[i, c]):
                return False
        for j in range(prm.shape[0]):
            c, vmin, vmax = 2 * j + 1, prm[j, 3], prm[j, 4]
            if y[i, c] + err[c] < vmin - slack[j] or y[i, c] - err[c] > vmax + slack[j]:
                return False
    return True


@njit(cache=True)
def advance_boxes(prm, lo, hi, inputs, bounds, dt, out_lo, out_hi):
    """Every row of ``[lo, hi]`` over the periods of ``inputs (S, n)`` (the ego's inputs; agent
    ``a`` of row ``i`` under ``bounds[s, i, a]``): :func:`propagate_box`'s corners, the same
    operations, without its argument checks (for the filter's own boxes)."""
    none = np.zeros((lo.shape[0], bounds.shape[2]), dtype=np.bool_)
    for i in range(lo.shape[0]):
        advance_box_row(prm, lo, hi, i, inputs, bounds, 0, inputs.shape[0], none, bounds[0, 0], dt,
                        out_lo, out_hi)


@njit(cache=True)
def consistent_box_kernel(prm, y, err, slack, inputs, bounds, lag, fb, env, has_prev, prev_lo,
                          prev_hi, restart_agent, dt, out_lo, out_hi, ego_bad, agent_bad):
    """One step of the consistent-state filter (``hmhs.supervisor.robust.SceneMeasuredController``)
    for every run: the measurement box of ``y`` (:func:`measurement_box`), propagated over the
    last ``lag`` periods of the history (``inputs (L, n)``, ``bounds (L, n, N, 2)``; a flagged
    agent ``fb[i, a]`` under its envelope ``env[a]``), intersected with the previous box
    ``[prev_lo, prev_hi]`` propagated over the last period (``has_prev``): a vehicle whose two
    boxes are farther apart than rounding is marked (``ego_bad``, ``agent_bad``) and restarts
    from its measurement box, as an agent with ``restart_agent[i, a]`` does; boxes that miss by
    rounding keep their touching point. Writes the new box (``hi >= lo``) into ``out_lo``,
    ``out_hi``; returns False (nothing written) for a reading that is not finite or whose speed
    lies farther than its error from ``[vmin, vmax]`` (:func:`measurement_box` names it)."""
    n, d = y.shape[0], y.shape[1]
    nv = prm.shape[0]
    if not reading_in_range(prm, y, err, slack):
        return False
    mlo, mhi = np.empty((n, d)), np.empty((n, d))
    for i in range(n):
        for c in range(d):
            mlo[i, c], mhi[i, c] = y[i, c] - err[c], y[i, c] + err[c]
        for j in range(nv):
            c, vmin, vmax = 2 * j + 1, prm[j, 3], prm[j, 4]
            mlo[i, c] = min(max(mlo[i, c], vmin), vmax)
            mhi[i, c] = min(max(mhi[i, c], vmin), vmax)
    L = inputs.shape[0]
    if lag:
        for i in range(n):
            advance_box_row(prm, mlo, mhi, i, inputs, bounds, L - lag, L, fb, env, dt, mlo, mhi)
    if not has_prev:
        for i in range(n):
            for c in range(d):
                out_lo[i, c], out_hi[i, c] = mlo[i, c], max(mhi[i, c], mlo[i, c])
        return True
    plo, phi = np.empty((n, d)), np.empty((n, d))
    none = np.zeros(fb.shape, dtype=np.bool_)
    for i in range(n):
        advance_box_row(prm, prev_lo, prev_hi, i, inputs, bounds, L - 1, L, none, env, dt, plo, phi)
        for j in range(nv):
            bad = False
            for c in range(2 * j, 2 * j + 2):
                gap = max(mlo[i, c] - phi[i, c], plo[i, c] - mhi[i, c])
                # farther apart than rounding: no admissible motion links the two boxes
                bad |= gap > 1e-6 * (1 + abs(phi[i, c]))
            if j == 0:
                ego_bad[i] |= bad
                restart = bad
            else:
                agent_bad[i, j - 1] |= bad
                restart = bad or restart_agent[i, j - 1]
            for c in range(2 * j, 2 * j + 2):
                if restart:
                    a, b = mlo[i, c], mhi[i, c]
                else:
                    a, b = max(mlo[i, c], plo[i, c]), min(mhi[i, c], phi[i, c])
                    if a > b:  # missed by rounding: the touching point, inside the propagated box
                        a = b = min(max(a, plo[i, c]), phi[i, c])
                out_lo[i, c], out_hi[i, c] = a, max(b, a)
    return True


def propagate_box(
    lo: np.ndarray,
    hi: np.ndarray,
    dynamics: Sequence[Any],
    inputs_lo: np.ndarray,
    inputs_hi: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Image of the boxes ``[lo, hi]`` after ``S`` periods ``dt`` (order preservation, module docstring).

    Parameters
    ----------
    lo, hi : (batch, 2V) arrays
        Lower and upper corners, speeds in ``[vmin, vmax]`` (as :func:`measurement_box` gives).
    dynamics : sequence of V ``LongitudinalDynamics``
    inputs_lo, inputs_hi : (batch, V) or (S, batch, V) arrays
        Lowest and highest constant input of each vehicle over each period (equal for a known
        input). A constant input is extremal: the comparison theorem bounds every measurable
        input signal with values in ``[u_lo, u_hi]`` by the constant extremes.

    Returns
    -------
    (lo, hi) : (batch, 2V) arrays, the corners advanced exactly (closed forms of
    ``hmhs.kinematics``; ``hi`` is kept ``>= lo`` against rounding when the box is a point).
    """
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    ulo = np.asarray(inputs_lo, dtype=np.float64)
    uhi = np.asarray(inputs_hi, dtype=np.float64)
    if ulo.ndim == 2:
        ulo, uhi = ulo[None], uhi[None]
    nv = len(dynamics)
    if lo.ndim != 2 or lo.shape[1] != 2 * nv or hi.shape != lo.shape:
        raise field_error(StateError, "box", f"lo and hi must have one shape (batch, {2 * nv})",
                          (lo.shape, hi.shape))
    if ulo.shape != (ulo.shape[0], lo.shape[0], nv) or uhi.shape != ulo.shape:
        raise field_error(StateError, "inputs", f"must have shape (batch, {nv}) or (S, batch, {nv})",
                          (ulo.shape, uhi.shape))
    if not (np.all(np.isfinite(ulo)) and np.all(np.isfinite(uhi))):
        raise field_error(StateError, "inputs", "must be finite")
    prm = np.array([d.params for d in dynamics], dtype=np.float64)
    out_lo, out_hi = np.empty_like(lo), np.empty_like(hi)
    _propagate_kernel(prm, lo, hi, np.ascontiguousarray(ulo), np.ascontiguousarray(uhi), float(dt),
                      out_lo, out_hi)
    return out_lo, out_hi


# ----------------------------------------------------------------------------------------------
# simulated sensing
# ----------------------------------------------------------------------------------------------


class SensorErrors:
    """Error sequences inside the bounds of a :class:`MeasurementModel`, for simulation.

    Policies (each entry of ``(p0, v0, p1, v1, ...)`` gets its own error):

    - ``random``: uniform in ``[−ē, ē]``, independent per step;
    - ``bias``: one constant per episode and entry, ``±ē`` (a random sign: the corners of the box);
    - ``adversarial``: a square wave ``±ē`` with period ``period`` steps, so that a reading made
      ``period / 2`` steps after another has the opposite error: the moving average
      ``(v̂(t) − v̂(t − T)) / T`` of an estimator is off by the full ``2 ē_v / T`` half of the time
      (``period = 2 T / dt``), and a per-step rule by ``2 ē_v / dt`` (``period = 2``); the
      position error has the opposite sign of the speed error (the reading lags while it reads
      fast). A random phase per episode.

    Parameters
    ----------
    model : MeasurementModel
    vehicles : int
    batch : int
    policy : str
        One of :data:`ERROR_POLICIES`.
    rng : numpy.random.Generator
    period : int
        Square-wave period of ``adversarial`` in steps (>= 2).
    """

    def __init__(
        self, model: MeasurementModel, vehicles: int, batch: int, policy: str,
        rng: np.random.Generator, period: int = 20,
    ) -> None:
        if policy not in ERROR_POLICIES:
            raise field_error(ModelError, "error_policy", f"must be one of {list(ERROR_POLICIES)}", policy)
        if isinstance(period, bool) or int(period) != period or period < 2:
            raise field_error(ModelError, "period", "must be an integer >= 2 (steps)", period)
        e_p, e_v = model.errors(vehicles)
        self.bound = np.empty(2 * vehicles)
        self.bound[0::2], self.bound[1::2] = e_p, e_v
        self.policy = policy
        self.batch = int(batch)
        self.period = int(period)
        self._rng = rng
        shape = (self.batch, 2 * vehicles)
        self._sign = np.where(rng.random(shape) < 0.5, -1.0, 1.0)
        self._phase = rng.integers(0, self.period, self.batch)

    def sample(self, k: int) -> np.ndarray:
        """Errors ``(batch, 2V)`` of the reading taken at step ``k``."""
        if self.policy == "random":
            return self._rng.uniform(-1.0, 1.0, self._sign.shape) * self.bound
        if self.policy == "bias":
            return self._sign * self.bound
        high = ((k + self._phase) % self.period) < self.period // 2
        s = np.where(high, 1.0, -1.0)[:, None]
        out = np.empty(self._sign.shape)
        out[:, 0::2] = -s * self.bound[0::2]
        out[:, 1::2] = s * self.bound[1::2]
        return out


class Sensor:
    """Noisy, delayed readings of a simulated run: ``y_k = x_{max(k−m, 0)} + e_k``.

    The reading available at step ``k`` is of the state ``m`` steps earlier (of the initial state
    while ``k < m``: the run starts with the sensor's first reading in flight), plus an error from
    ``errors`` (none when ``errors`` is None). :attr:`time_index` is the step the reading refers
    to. Call :meth:`observe` once per step, in order.
    """

    def __init__(self, model: MeasurementModel, dt: float, errors: SensorErrors | None = None) -> None:
        self.model = model
        self.m, self.a = model.delay_steps(dt)
        self.errors = errors
        self._history: list[np.ndarray] = []
        self.k = 0
        self.time_index = 0
        self.reading: np.ndarray | None = None

    def observe(self, true_state: np.ndarray) -> np.ndarray:
        """The reading at the current step, given the true state now; advances the step."""
        x = np.array(true_state, dtype=float)
        self._history.append(x)
        if len(self._history) > self.m + 1:
            self._history.pop(0)
        self.time_index = max(self.k - self.m, 0)
        y = self._history[0].copy()
        if self.errors is not None:
            y += self.errors.sample(self.k)
        self.reading = y
        self.k += 1
        return y


@dataclass(frozen=True)
class ErrorSetting:
    """How a simulated run is sensed: the model, the error policy, and who knows about it.

    Parameters
    ----------
    model : MeasurementModel
    policy : str or None
        One of :data:`ERROR_POLICIES`, or None for exact readings (delays only).
    robust : bool
        True: the robust supervisor and estimators (they know the bounds and delays). False: the
        negative control, the exact supervisor and estimators fed the readings as states.
    seed : int
        Seed of the error sequences.
    period : int or None
        Square-wave period of ``adversarial`` in steps (None: twice the estimator's window for a
        moving-average rule, 2 for a per-step rule).
    envelope : (low, high) or None
        Acceleration envelope of an agent outside the model; with it a :mod:`hmhs.monitor`
        monitor watches the agent and the supervisor falls back to the envelope on a violation.
    """

    model: MeasurementModel
    policy: str | None = "random"
    robust: bool = True
    seed: int = 0
    period: int | None = None
    envelope: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.model, MeasurementModel):
            raise field_error(ModelError, "model", "must be a MeasurementModel", type(self.model).__name__)
        if self.policy is not None and self.policy not in ERROR_POLICIES:
            raise field_error(ModelError, "error_policy", f"must be one of {list(ERROR_POLICIES)}",
                              self.policy)
        if self.envelope is not None:
            from hmhs.monitor import Envelope

            env = Envelope(*self.envelope)
            object.__setattr__(self, "envelope", (env.low, env.high))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description."""
        return {**self.model.to_dict(), "error_policy": self.policy, "robust": self.robust,
                "error_seed": self.seed, "envelope": None if self.envelope is None else list(self.envelope)}


def setting_from_options(
    position_error: Any = None,
    speed_error: Any = None,
    measurement_delay: Any = None,
    actuation_delay: Any = None,
    error_policy: str | None = None,
    ignore_errors: bool = False,
    envelope: Any = None,
    seed: int = 0,
    dt: float | None = None,
    prefix: str = "--",
) -> ErrorSetting | None:
    """An :class:`ErrorSetting` from command-line or file options; None when none is given.

    Every bad value raises ``ConfigError`` naming the option (``--speed-error: must be finite
    and >= 0 (got -1.0)``); with ``dt`` the delays are checked to be multiples of it. Unset
    bounds and delays are 0; the error policy defaults to ``random``.
    """
    from hmhs.errors import ConfigError

    given = (position_error, speed_error, measurement_delay, actuation_delay, error_policy, envelope)
    if all(v is None for v in given) and not ignore_errors:
        return None
    names = {"position_error": "position-error", "speed_error": "speed-error",
             "measurement_delay": "measurement-delay", "actuation_delay": "actuation-delay",
             "error_policy": "error-policy", "envelope.low": "envelope", "envelope.high": "envelope",
             "envelope": "envelope"}
    try:
        model = MeasurementModel(
            0.0 if position_error is None else position_error, 0.0 if speed_error is None else speed_error,
            0.0 if measurement_delay is None else measurement_delay,
            0.0 if actuation_delay is None else actuation_delay,
        )
        if dt is not None:
            model.delay_steps(dt)
        return ErrorSetting(model, policy=error_policy or "random", robust=not ignore_errors, seed=int(seed),
                            envelope=None if envelope is None else tuple(envelope))
    except ModelError as exc:
        field, _, rest = str(exc).partition(": ")
        head = field.split("[")[0]
        opt = names.get(head, head)
        opt = opt if prefix == "--" else head
        raise ConfigError(f"{prefix}{opt}{field[len(head):]}: {rest}") from None
