"""Longitudinal vehicle kinematics along a path, exact under piecewise-constant inputs (public).

One vehicle moves along its own path: ``ṗ = v``, ``v̇ = k1 u − k2 v² − k3`` while
``v ∈ (vmin, vmax)``, ``v̇ = 0`` at a bound when the acceleration pushes outward (eq. (1)-(2) of
the paper; for a human driver use ``k1 = 1, k2 = k3 = 0`` and ``u`` = its acceleration
``βq + d``). This module gives, in closed form and in numba, everything the capture sets,
supervisors and closed loops need: the state after a time (:func:`advance`, :func:`state_after`),
the first time a travelled distance is reached (:func:`time_to`), the last time it is not yet
exceeded (:func:`time_past`), occupancy windows of an interval (:func:`occupancy_window`,
:func:`window`) and cheap bounds deciding time comparisons (:func:`time_bounds`,
:func:`time_before`).

Closed forms
------------
With constant input the speed obeys ``v̇ = c − k2 v²``, ``c = k1 u − k3``, until it saturates at a
bound (then it is constant), or it tends to the terminal speed ``sqrt(c / k2)`` when that lies
inside ``[vmin, vmax]``. Speed as a function of travelled distance:
``v² = v0² − (c − k2 v0²) expm1(−2 k2 Δp) / k2`` (``v0² + 2 c Δp`` when ``k2 = 0``); time as a
function of distance: ``log1p`` / ``atan`` / ``expm1`` forms for ``c > 0``, ``c < 0``, ``c = 0``
(``2 Δp / (v0 + v)`` when ``k2 = 0``), all free of catastrophic cancellation.

Vehicles that stop (``vmin = 0``)
--------------------------------
SUMO and highway-env drivers stop at junctions, so ``vmin = 0`` is allowed. The position is then
nondecreasing instead of strictly increasing: a vehicle braking to a standstill covers a finite
distance ``dps`` and never reaches a point beyond it, so :func:`time_to` returns ``+inf`` there,
and :func:`time_past` (the last time the position is still ``<= p0 + dp``) is ``+inf`` when the
vehicle stops at or before that point. The occupancy set ``{t : lo <= p(t) <= hi}`` of a closed
interval is still one closed interval ``[time_to(lo − p0), time_past(hi − p0)]``, empty iff its
start is ``+inf`` (or the vehicle is already past ``hi``). No kernel divides by a zero speed.
Prop. 15 itself (:mod:`hmhs.pre.order`) needs ``vmin > 0`` (its speed bound ζ); the plan
supervisor of :mod:`hmhs.supervisor.plans` handles ``vmin = 0``.

Speeds outside ``[vmin, vmax]`` by at most :func:`speed_slack` are rounding and are clipped onto
the bound (:func:`clip_speed`); farther out they raise ``StateError`` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs._jit import njit
from hmhs.errors import ModelError, StateError, field_error
from hmhs.tolerances import POSITION_ATOL, REL_TOL, TIME_ATOL

__all__ = [
    "LongitudinalDynamics",
    "advance",
    "band_window",
    "check_accel_bounds",
    "check_finite",
    "check_interval",
    "clip_speed",
    "kernel_tolerances",
    "nb_guard",
    "occupancy_window",
    "speed_error",
    "speed_slack",
    "state_after",
    "time_before",
    "time_bounds",
    "time_bounds_sel",
    "time_past",
    "time_to",
    "window",
]

_INF = math.inf


def check_finite(cls: type, field: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise field_error(cls, field, "must be a real number", value) from None
    if not math.isfinite(x):
        raise field_error(cls, field, "must be finite", x)
    return x


@dataclass(frozen=True)
class LongitudinalDynamics:
    """Longitudinal dynamics of one vehicle along its path, eq. (1)-(2).

    ``ṗ = v``, ``v̇ = k1 u − k2 v² − k3`` while ``v ∈ (vmin, vmax)``; ``v̇ = 0`` at ``vmin``
    (``vmax``) when the acceleration is negative (positive). For vehicle 2 use ``k1 = 1``,
    ``k2 = k3 = 0`` and ``u`` = the acceleration ``βq + d``.

    Parameters
    ----------
    vmin, vmax : float
        Speed bounds, ``0 <= vmin < vmax``. ``vmin > 0`` is the speed bound ``ζ`` of Prop. 15;
        ``vmin = 0`` lets the vehicle stop (module docstring).
    k1 : float
        Input gain, ``> 0`` (order preservation in the input).
    k2 : float
        Air-drag coefficient, ``>= 0``.
    k3 : float
        Static friction term (any finite value).
    """

    vmin: float
    vmax: float
    k1: float = 1.0
    k2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("vmin", "vmax", "k1", "k2", "k3"):
            object.__setattr__(self, name, check_finite(ModelError, name, getattr(self, name)))
        if self.k1 <= 0:
            raise field_error(ModelError, "k1", "must be > 0", self.k1)
        if self.k2 < 0:
            raise field_error(ModelError, "k2", "must be >= 0", self.k2)
        if self.vmin < 0:
            raise field_error(ModelError, "vmin", "must be >= 0 (vehicles never reverse)", self.vmin)
        if self.vmin >= self.vmax:
            raise field_error(ModelError, "vmax", f"must be > vmin = {self.vmin!r}", self.vmax)

    def drive(self, u: float) -> float:
        """``c = k1 u − k3``: the speed-independent part of the acceleration under input ``u``."""
        return self.k1 * float(u) - self.k3

    def rate(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``v̇`` of eq. (1)-(2), vectorised: ``k1 u − k2 v² − k3``, 0 when it pushes past a bound."""
        accel = self.k1 * u - self.k2 * v**2 - self.k3
        stop = ((v <= self.vmin) & (accel < 0)) | ((v >= self.vmax) & (accel > 0))
        return np.where(stop, 0.0, accel)

    @property
    def params(self) -> tuple[float, float, float, float, float]:
        """``(k1, k2, k3, vmin, vmax)``: the packed layout every kernel of this module takes."""
        return (self.k1, self.k2, self.k3, self.vmin, self.vmax)


def check_interval(cls: type, field: str, value: object) -> tuple[float, float]:
    try:
        lo, hi = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise field_error(cls, field, "must be a pair (lo, hi)", value) from None
    lo = check_finite(cls, f"{field}[0]", lo)
    hi = check_finite(cls, f"{field}[1]", hi)
    if not lo < hi:
        raise field_error(cls, field, "must satisfy lo < hi", (lo, hi))
    return (lo, hi)



# ----------------------------------------------------------------------------------------------
# closed-form single-agent motion under a constant input (numba)
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _over(dp, v):
    """``dp / v`` for a constant speed ``v >= 0``: ``+inf`` when the vehicle stands still."""
    if v <= 0.0:
        return _INF
    return dp / v


@njit(cache=True)
def nb_guard(t, atol, rtol):
    """``hmhs.tolerances.guard(t, atol, rtol)`` inside numba (tolerances passed, not frozen)."""
    return atol + rtol * abs(t)


@njit(cache=True)
def _time_of_speed(c, k2, v0, v):
    """Time for the unsaturated speed to go from ``v0`` to ``v`` (``k2 > 0``, ``v`` reachable)."""
    if c > 0.0:
        a = math.sqrt(c / k2)
        # a − v = (c − k2 v²) / (k2 (a + v)): no cancellation when v is near a
        amv = (c - k2 * v * v) / (k2 * (a + v))
        return math.log1p(2.0 * a * (v - v0) / (amv * (a + v0))) / (2.0 * k2 * a)
    if c == 0.0:
        return (v0 - v) / (k2 * v * v0)
    b = math.sqrt(-c / k2)
    return math.atan(b * (v0 - v) / (b * b + v * v0)) / (k2 * b)


@njit(cache=True)
def _profile(c, k2, v0, vmin, vmax):
    """Speed profile under the constant drive ``c``: ``(kind, dp_sat, t_sat, v_sat)``.

    kind 0: constant speed ``v0`` (at rest in ``v̇ = c − k2 v²``, or pushed against a bound);
    kind 1: unsaturated forever (tends to the terminal speed inside the bounds);
    kind 2: reaches the bound ``v_sat`` after distance ``dp_sat`` and time ``t_sat``.
    """
    g0 = c - k2 * v0 * v0
    if g0 > 0.0 and v0 < vmax:
        if k2 > 0.0 and c - k2 * vmax * vmax <= 0.0:
            return 1, _INF, _INF, vmax
        if k2 == 0.0:
            return 2, (vmax - v0) * (vmax + v0) / (2.0 * c), (vmax - v0) / c, vmax
        dps = -math.log1p(-k2 * (vmax - v0) * (vmax + v0) / g0) / (2.0 * k2)
        return 2, dps, _time_of_speed(c, k2, v0, vmax), vmax
    if g0 < 0.0 and v0 > vmin:
        if k2 > 0.0 and c - k2 * vmin * vmin >= 0.0:
            return 1, _INF, _INF, vmin
        if k2 == 0.0:
            return 2, (v0 - vmin) * (v0 + vmin) / (-2.0 * c), (v0 - vmin) / (-c), vmin
        dps = -math.log1p(k2 * (v0 - vmin) * (v0 + vmin) / g0) / (2.0 * k2)
        return 2, dps, _time_of_speed(c, k2, v0, vmin), vmin
    return 0, _INF, _INF, v0


@njit(cache=True)
def _transient_time(c, k2, v0, v, dp, m):
    """Time to travel ``dp > 0`` with unsaturated speed from ``v0``, arriving at speed ``v``.

    ``m = expm1(−2 k2 dp)`` (already computed by the caller; unused when ``k2 = 0``).
    """
    if k2 == 0.0:
        return 2.0 * dp / (v0 + v)
    y = 2.0 * k2 * dp
    if c > 0.0:
        a = math.sqrt(c / k2)
        kk = 2.0 * a * (a + v) / ((v + v0) * (a + v0))
        if y < 1.0:
            # expm1(y) = −m / (1 + m): no second exponential
            return math.log1p(-kk * m / (1.0 + m)) / (2.0 * k2 * a)
        # log(1 + K (e^y − 1)) = y + log(K + (1 − K) e^-y): no overflow for large y
        return (y + math.log(kk + (1.0 - kk) * (1.0 + m))) / (2.0 * k2 * a)
    if c == 0.0:
        return math.expm1(k2 * dp) / (k2 * v0)
    b = math.sqrt(-c / k2)
    dv = (c - k2 * v0 * v0) * m / k2 / (v0 + v)  # v0 − v >= 0
    return math.atan(b * dv / (b * b + v * v0)) / (k2 * b)


@njit(cache=True)
def _transient_state(c, k2, v0, t):
    """``(Δp, v)`` after time ``t >= 0`` with unsaturated speed from ``v0`` (closed form)."""
    if k2 == 0.0:
        v = v0 + c * t
        return t * (v0 + v) * 0.5, v
    if c > 0.0:
        a = math.sqrt(c / k2)
        lam = k2 * a
        e = math.exp(-2.0 * lam * t)
        m = math.expm1(-2.0 * lam * t)
        amv0 = (c - k2 * v0 * v0) / (k2 * (a + v0))  # a − v0
        r = amv0 / (a + v0)
        v = a * (1.0 - r * e) / (1.0 + r * e)
        if 2.0 * lam * t < 1.0:
            dp = -math.log1p(m * (v + v0) / ((1.0 + r * e) * (a + v0))) / (2.0 * k2)
        else:
            dp = a * t + math.log1p(r * m / (1.0 + r)) / k2
        return dp, v
    if c == 0.0:
        v = v0 / (1.0 + k2 * v0 * t)
        return math.log1p(k2 * v0 * t) / k2, v
    b = math.sqrt(-c / k2)
    tt = math.tan(k2 * b * t)
    v = b * (v0 - b * tt) / (b + v0 * tt)
    dp = -math.log1p(-tt * (v + v0) / (b + v0 * tt)) / (2.0 * k2)
    return dp, v


@njit(cache=True)
def time_to(c, k2, v0, vmin, vmax, dp):
    """First time the travelled distance reaches ``dp`` (0 if ``dp <= 0``), saturation included.

    The unsaturated speed at ``dp`` (``v² = v0² − g0 expm1(−2 k2 dp) / k2``) tells whether a bound
    is reached first; only then are the saturation distance and time computed.
    """
    if dp <= 0.0:
        return 0.0
    g0 = c - k2 * v0 * v0
    if g0 > 0.0 and v0 < vmax:
        vb = vmax
    elif g0 < 0.0 and v0 > vmin:
        vb = vmin
    else:
        return _over(dp, v0)
    if k2 == 0.0:
        m = 0.0
        w = v0 * v0 + 2.0 * c * dp
    else:
        m = math.expm1(-2.0 * k2 * dp)
        w = v0 * v0 - g0 * m / k2
        if c - k2 * vb * vb == 0.0 or (c - k2 * vb * vb > 0.0) != (g0 > 0.0):
            # terminal speed between v0 and the bound (inclusive): never saturates
            return _transient_time(c, k2, v0, math.sqrt(w), dp, m)
    if (vb == vmax and w < vmax * vmax) or (vb == vmin and w > vmin * vmin):
        return _transient_time(c, k2, v0, math.sqrt(w), dp, m)
    _, dps, ts, _ = _profile(c, k2, v0, vmin, vmax)
    if vb <= 0.0:
        # stops (vmin = 0) after dps: dp beyond the stopping point is never reached
        return ts if dp <= dps else _INF
    return ts + max(dp - dps, 0.0) / vb


@njit(cache=True)
def state_after(c, k2, v0, vmin, vmax, t):
    """``(Δp, v)`` after time ``t >= 0`` under the constant drive ``c``, saturation included."""
    if t <= 0.0:
        return 0.0, v0
    kind, dps, ts, vs = _profile(c, k2, v0, vmin, vmax)
    if kind == 0:
        return v0 * t, v0
    if kind == 2 and t >= ts:
        return dps + vs * (t - ts), vs
    dp, v = _transient_state(c, k2, v0, t)
    # the transient never crosses a bound; clip rounding
    return dp, min(max(v, vmin), vmax)


@njit(cache=True)
def time_past(c, k2, v0, vmin, vmax, dp):
    """Last time the travelled distance is still ``<= dp`` (``dp >= 0``); 0 if ``dp < 0``.

    Equals :func:`time_to` unless the vehicle comes to rest for ever at or before ``dp``
    (``vmin = 0``: standing still, or braking to a standstill within ``dp``); then ``+inf``
    (it stays at or before that point for ever). Rounding errs towards ``+inf`` (a later exit).
    """
    if dp < 0.0:
        return 0.0
    if vmin <= 0.0:
        kind, dps, _, vs = _profile(c, k2, v0, vmin, vmax)
        if kind == 0 and v0 <= 0.0:
            return _INF
        if kind == 2 and vs <= 0.0 and dp >= dps:
            return _INF
    return time_to(c, k2, v0, vmin, vmax, dp)


@njit(cache=True)
def window(c, k2, v0, vmin, vmax, p0, lo, hi):
    """Occupancy window ``[t_in, t_out]`` of ``[lo, hi]`` under the constant drive ``c``.

    ``(inf, -inf)`` if already past ``hi``; ``t_in = inf`` (empty window) if the vehicle stops
    before ``lo`` (``vmin = 0``).
    """
    if p0 > hi:
        return _INF, -_INF
    return time_to(c, k2, v0, vmin, vmax, lo - p0), time_past(c, k2, v0, vmin, vmax, hi - p0)


def speed_slack(vmax: float) -> float:
    return POSITION_ATOL + REL_TOL * abs(vmax)



@njit(cache=True)
def clip_speed(v, vmin, vmax, slack):
    """Clip ``v`` onto ``[vmin, vmax]`` within ``slack``; NaN if it is out of range or non-finite."""
    if not (v >= vmin - slack and v <= vmax + slack):
        return math.nan
    return min(max(v, vmin), vmax)


def speed_error(field: str, dyn: LongitudinalDynamics, value: float) -> StateError:
    err = field_error(
        StateError,
        field,
        f"speed must be finite and in [vmin, vmax] = [{dyn.vmin!r}, {dyn.vmax!r}] (eq. (1)-(2))",
        float(value),
    )
    assert isinstance(err, StateError)
    return err


# ----------------------------------------------------------------------------------------------
# vectorised single-agent API
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _advance_kernel(prm, slack, p, v, u, dt, out_p, out_v):
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    for i in range(p.size):
        vi = clip_speed(v[i], vmin, vmax, slack)
        if not (math.isfinite(p[i]) and math.isfinite(u[i]) and math.isfinite(dt[i])):
            return i, 1
        if math.isnan(vi):
            return i, 2
        if dt[i] < 0.0:
            return i, 3
        dp, vn = state_after(k1 * u[i] - k3, k2, vi, vmin, vmax, dt[i])
        out_p[i] = p[i] + dp
        out_v[i] = vn
    return -1, 0


@njit(cache=True)
def _window_kernel(prm, slack, lo, hi, p, v, u, out_in, out_out):
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    for i in range(p.size):
        vi = clip_speed(v[i], vmin, vmax, slack)
        if not (math.isfinite(p[i]) and math.isfinite(u[i])):
            return i, 1
        if math.isnan(vi):
            return i, 2
        a, b = window(k1 * u[i] - k3, k2, vi, vmin, vmax, p[i], lo, hi)
        out_in[i] = a
        out_out[i] = b
    return -1, 0


def _broadcast(**arrays: Any) -> tuple[tuple[int, ...], list[np.ndarray]]:
    try:
        bc = np.broadcast_arrays(*[np.asarray(a, dtype=np.float64) for a in arrays.values()])
    except ValueError:
        shapes = {k: np.shape(a) for k, a in arrays.items()}
        raise field_error(StateError, ",".join(arrays), "must broadcast together", shapes) from None
    shape = bc[0].shape
    return shape, [np.ascontiguousarray(a).ravel() for a in bc]


def _raise_kernel(code: int, idx: int, names: list[str], flat: list[np.ndarray],
                  dyn: LongitudinalDynamics) -> None:
    if code == 1:
        for name, arr in zip(names, flat, strict=True):
            if not math.isfinite(arr[idx]):
                raise field_error(StateError, name, "must be finite", float(arr[idx]))
    if code == 2:
        raise speed_error("v", dyn, float(flat[1][idx]))
    if code == 3:
        raise field_error(StateError, "dt", "must be >= 0", float(flat[-1][idx]))


def advance(
    dynamics: LongitudinalDynamics, p: Any, v: Any, u: Any, dt: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Exact state after ``dt`` under the constant input ``u`` (eq. (1)-(2), saturation included).

    Closed-form solution of ``v̇ = c − k2 v²`` (``c = k1 u − k3``) with the speed saturated to
    ``[vmin, vmax]``. Vectorised: ``p, v, u, dt`` broadcast together.

    Returns
    -------
    (p_next, v_next) : ndarray
        Arrays of the broadcast shape (0-d for scalar inputs).
    """
    shape, flat = _broadcast(p=p, v=v, u=u, dt=dt)
    out_p = np.empty_like(flat[0])
    out_v = np.empty_like(flat[0])
    idx, code = _advance_kernel(
        np.array(dynamics.params), speed_slack(dynamics.vmax), *flat, out_p, out_v
    )
    if code:
        _raise_kernel(code, idx, ["p", "v", "u", "dt"], flat, dynamics)
    return out_p.reshape(shape), out_v.reshape(shape)


def occupancy_window(
    dynamics: LongitudinalDynamics, p: Any, v: Any, u: Any, lo: float, hi: float
) -> tuple[np.ndarray, np.ndarray]:
    """Times during which the agent under the constant input ``u`` is in ``[lo, hi]`` (exact).

    The position is nondecreasing (``ṗ = v >= vmin >= 0``), so the set of such times is the
    closed window ``[t_in, t_out]``: ``t_in = 0`` if already inside. If the agent is already
    past (``p > hi``) the window is empty and the sentinel ``(t_in, t_out) = (+inf, -inf)`` is
    returned (no NaN; every overlap test ``max(t_in, ·) <= min(t_out, ·)`` fails on it). A
    vehicle that stops before ``lo`` (``vmin = 0``) has ``t_in = +inf`` (empty); one that stops
    inside ``[lo, hi]`` has ``t_out = +inf``.

    Returns
    -------
    (t_in, t_out) : ndarray
        Arrays of the broadcast shape of ``p, v, u``.
    """
    lo, hi = check_interval(StateError, "(lo, hi)", (lo, hi))
    shape, flat = _broadcast(p=p, v=v, u=u)
    t_in = np.empty_like(flat[0])
    t_out = np.empty_like(flat[0])
    idx, code = _window_kernel(
        np.array(dynamics.params), speed_slack(dynamics.vmax), lo, hi, *flat, t_in, t_out
    )
    if code:
        _raise_kernel(code, idx, ["p", "v", "u"], flat, dynamics)
    return t_in.reshape(shape), t_out.reshape(shape)



@njit(cache=True)
def _kin_time(a, v0, vb, dp):
    """Time to travel ``dp > 0`` at constant acceleration ``a`` from ``v0``, the speed held at
    ``vb`` once reached (``vb >= v0`` if ``a > 0``, ``vb <= v0`` if ``a < 0``)."""
    if a == 0.0:
        return _over(dp, v0)
    w = v0 * v0 + 2.0 * a * dp
    if (a > 0.0 and w < vb * vb) or (a < 0.0 and w > vb * vb):
        return 2.0 * dp / (v0 + math.sqrt(w))
    if vb <= 0.0:
        # braking to a standstill (vmin = 0): dp is reached only if w = 0 exactly
        return (vb - v0) / a if w >= 0.0 else _INF
    return (vb - v0) / a + (dp - (vb - v0) * (vb + v0) / (2.0 * a)) / vb


@njit(cache=True)
def time_bounds(c, k2, v0, vmin, vmax, dp):
    """Bounds ``lo <= time_to(...) <= hi`` from constant-acceleration comparison systems.

    Exact (``lo = hi``) when ``k2 = 0``. With drag, the speed is monotone under a constant
    input, so the acceleration ``c − k2 v²`` stays between its values at ``v0`` and at the bound
    the speed moves towards; the speeds of the two constant-acceleration systems (saturated at
    the same bound) bracket the true speed (comparison theorem), hence the times.
    """
    if dp <= 0.0:
        return 0.0, 0.0
    if k2 == 0.0:
        t = time_to(c, k2, v0, vmin, vmax, dp)
        return t, t
    g0 = c - k2 * v0 * v0
    if g0 >= 0.0:
        if g0 == 0.0 or v0 >= vmax:
            t = _over(dp, v0)
            return t, t
        a_lo = c - k2 * vmax * vmax  # acceleration at vmax: the smallest one on [v0, vmax]
        hi = _kin_time(a_lo, v0, vmax, dp) if a_lo > 0.0 else _over(dp, v0)
        return _kin_time(g0, v0, vmax, dp), hi
    if v0 <= vmin:
        t = _over(dp, v0)
        return t, t
    a_hi = c - k2 * vmin * vmin  # acceleration at vmin: the largest one on [vmin, v0]
    lo = _kin_time(a_hi, v0, vmin, dp) if a_hi < 0.0 else _over(dp, v0)
    return lo, _kin_time(g0, v0, vmin, dp)


# ----------------------------------------------------------------------------------------------
# the same closed forms with selects instead of data-dependent branches
# ----------------------------------------------------------------------------------------------
# On random states the branch "saturates within dp or not" is a coin flip; mispredicted it costs
# more than evaluating both closed forms. These variants evaluate both and select, with the same
# operations per alternative, so they return the reference functions' values bit for bit
# (tests/test_plans_kernels.py). ``error_model="numpy"``: a discarded alternative may divide by
# zero or take the square root of a negative number without raising.


@njit(cache=True, error_model="numpy")
def _kin_time_sel(a, v0, vb, dp):
    """:func:`_kin_time` by selection."""
    w = v0 * v0 + 2.0 * a * dp
    tr = 2.0 * dp / (v0 + math.sqrt(w))
    sat = (vb - v0) / a + (dp - (vb - v0) * (vb + v0) / (2.0 * a)) / vb
    stop = (vb - v0) / a if w >= 0.0 else _INF
    r = stop if vb <= 0.0 else sat
    transient = ((a > 0.0) & (w < vb * vb)) | ((a < 0.0) & (w > vb * vb))
    r = tr if transient else r
    if a == 0.0:
        r = _over(dp, v0)
    return r


@njit(cache=True, error_model="numpy")
def _time_to_k0_sel(c, v0, vmin, vmax, dp):
    """:func:`time_to` for ``k2 = 0`` and ``dp > 0`` by selection."""
    up = (c > 0.0) & (v0 < vmax)
    down = (c < 0.0) & (v0 > vmin)
    vb = vmax if up else vmin
    w = v0 * v0 + 2.0 * c * dp
    tr = 2.0 * dp / (v0 + math.sqrt(w))
    dps_up = (vmax - v0) * (vmax + v0) / (2.0 * c)
    ts_up = (vmax - v0) / c
    dps_dn = (v0 - vmin) * (v0 + vmin) / (-2.0 * c)
    ts_dn = (v0 - vmin) / (-c)
    dps = dps_up if up else dps_dn
    ts = ts_up if up else ts_dn
    sat = ts + max(dp - dps, 0.0) / vb
    if vb <= 0.0:
        sat = ts if dp <= dps else _INF
    transient = ((vb == vmax) & (w < vmax * vmax)) | ((vb == vmin) & (w > vmin * vmin))
    r = tr if transient else sat
    if not (up | down):
        r = _over(dp, v0)
    return r


@njit(cache=True, error_model="numpy")
def time_bounds_sel(c, k2, v0, vmin, vmax, dp):
    """:func:`time_bounds`, bit for bit, with selects in place of the saturation branches
    (faster on states whose saturation is unpredictable)."""
    if dp <= 0.0:
        return 0.0, 0.0
    if k2 == 0.0:
        t = _time_to_k0_sel(c, v0, vmin, vmax, dp)
        return t, t
    g0 = c - k2 * v0 * v0
    if g0 >= 0.0:
        if g0 == 0.0 or v0 >= vmax:
            t = _over(dp, v0)
            return t, t
        a_lo = c - k2 * vmax * vmax
        hi = _kin_time_sel(a_lo, v0, vmax, dp) if a_lo > 0.0 else _over(dp, v0)
        return _kin_time_sel(g0, v0, vmax, dp), hi
    if v0 <= vmin:
        t = _over(dp, v0)
        return t, t
    a_hi = c - k2 * vmin * vmin
    lo = _kin_time_sel(a_hi, v0, vmin, dp) if a_hi < 0.0 else _over(dp, v0)
    return lo, _kin_time_sel(g0, v0, vmin, dp)


@njit(cache=True)
def time_before(c1, k21, v1, vmin1, vmax1, dp1, c2, k22, v2, vmin2, vmax2, dp2, atol, rtol):
    """``T1(dp1) <= T2(dp2) + guard(T2(dp2))``, evaluating the closed-form times only when the
    bounds of ``time_bounds`` do not decide it (exact implications: ``guard`` is nondecreasing
    in ``t``)."""
    lo1, hi1 = time_bounds(c1, k21, v1, vmin1, vmax1, dp1)
    lo2, hi2 = time_bounds(c2, k22, v2, vmin2, vmax2, dp2)
    if lo1 > hi2 + nb_guard(hi2, atol, rtol):
        return False
    if hi1 <= lo2 + nb_guard(lo2, atol, rtol):
        return True
    # lo == hi means the bound is the exact time already (k2 = 0 or constant speed)
    t2 = lo2 if lo2 == hi2 else time_to(c2, k22, v2, vmin2, vmax2, dp2)
    thr = t2 + nb_guard(t2, atol, rtol)
    if lo1 > thr:
        return False
    if hi1 <= thr:
        return True
    return time_to(c1, k21, v1, vmin1, vmax1, dp1) <= thr



def check_accel_bounds(value: object, field: str = "accel") -> tuple[float, float]:
    try:
        lo, hi = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise field_error(ModelError, field, "must be a pair (a_low, a_high)", value) from None
    lo = check_finite(ModelError, f"{field}[0]", lo)
    hi = check_finite(ModelError, f"{field}[1]", hi)
    if lo > hi:
        raise field_error(ModelError, field, "must satisfy a_low <= a_high", (lo, hi))
    return (lo, hi)




@njit(cache=True)
def band_window(prm, p, v, lo, hi, a_low, a_high):
    """``(t_in, t_out)``: a vehicle whose input is any signal in ``[a_low, a_high]`` can be in
    ``[lo, hi]`` only at times in ``[t_in, t_out]``.

    ``t_in`` is the entry time under the constant top ``a_high``, ``t_out`` the exit time
    (:func:`time_past`) under the constant bottom ``a_low``: by order preservation every
    admissible signal lies between these two extremal trajectories (Prop. 15's argument; with
    the bounds of ``Reach(q̂)`` this is the band of Lemma 1). ``(inf, -inf)`` if already past
    ``hi``; ``t_in = inf`` if even the top input stops the vehicle before ``lo``. ``prm`` is
    :attr:`LongitudinalDynamics.params`.
    """
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    if p > hi:
        return _INF, -_INF
    t_in = time_to(k1 * a_high - k3, k2, v, vmin, vmax, lo - p)
    t_out = time_past(k1 * a_low - k3, k2, v, vmin, vmax, hi - p)
    return t_in, t_out


def kernel_tolerances(*dynamics: LongitudinalDynamics) -> np.ndarray:
    """``[TIME_ATOL, REL_TOL, speed_slack(vehicle 1), speed_slack(vehicle 2), ...]`` for kernels."""
    return np.array([TIME_ATOL, REL_TOL, *(speed_slack(d.vmax) for d in dynamics)])
