"""Exact predecessor operator for two-agent order-preserving games (Def. 22, Prop. 15).

The intersection application (Sec. IV-B, Sec. VIII): ``x = (p1, v1, p2, v2)``; each vehicle moves
along its own path with ``p̈ = k1 u − k2 v² − k3`` and the speed saturated to ``[vmin, vmax]``
(eq. (1)-(2): ``v̇ = 0`` at a bound when the acceleration pushes outward). Vehicle 1 is
controlled, ``u ∈ [u_low, u_high]``. Vehicle 2 is the human driver with hidden mode: under an
estimate ``q̂`` its input (an acceleration, ``LongitudinalDynamics(k1=1, k2=0, k3=0)``) is any
measurable signal in ``∪_{q∈q̂} [βq − d̄, βq + d̄]``, the mode switching arbitrarily inside ``q̂``
(Def. 10 (iii)). ``Bad = {p1 ∈ [L1, U1] and p2 ∈ [L2, U2]}`` (closed, velocities free).

Method and proof obligation
---------------------------
``Pre(q̂, Bad)_u`` is the set of states from which SOME vehicle-2 signal brings the system into
``Bad`` while vehicle 1 applies the constant input ``u`` (Prop. 15 uses ``u = u_L`` and
``u = u_H``).

1. With constant ``u`` vehicle 1 is deterministic and ``ṗ1 = v1 >= vmin > 0``, so ``p1`` is
   continuous and strictly increasing: it occupies ``[L1, U1]`` exactly during the closed window
   ``[t1_in, t1_out] = [T_u(L1), T_u(U1)]`` (``T_u(x)`` = first time ``p1 = x``, 0 if already
   past ``x``), empty if ``p1 > U1`` already.
2. The flow of ``v̇ = k1 a − k2 v² − k3`` with saturation is order preserving in the initial state
   and in the input (comparison theorem for a scalar ODE; the saturation is a monotone
   projection). So the positions vehicle 2 can occupy at time ``t`` are bounded by
   ``p2_min(t)`` (constant ``a_low``) and ``p2_max(t)`` (constant ``a_high``), and every
   intermediate value is attained: the signal ``a_high`` on ``[0, s)``, ``a_low`` after, gives a
   position at time ``t`` continuous in ``s`` that runs from ``p2_min(t)`` (``s = 0``) to
   ``p2_max(t)`` (``s = t``). Only the extremes ``a_low = min(βq − d̄)``,
   ``a_high = max(βq + d̄)`` matter (the union of mode intervals need not be connected).
3. Both bounds are continuous and strictly increasing in ``t``, so vehicle 2 can be inside
   ``[L2, U2]`` at time ``t`` iff ``tA <= t <= tB``, ``tA = T_high(L2)`` (earliest arrival),
   ``tB = T_low(U2)`` (latest exit); never if ``p2 > U2``.
4. Hence ``x ∈ Pre_u`` iff ``[t1_in, t1_out] ∩ [tA, tB] ≠ ∅`` (all times are ``>= 0``), i.e.
   ``t1_in <= tB`` and ``tA <= t1_out``. A witness signal is ``a_high`` until a switch time then
   ``a_low`` (tests reconstruct it).
5. Prop. 15: ``Pre(q̂, Bad) = Pre_L ∩ Pre_H``. Since ``t1_in``/``t1_out`` are nonincreasing in
   ``u``, ``x ∈ Pre_L ∩ Pre_H`` iff ``t1_in(u_L) <= tB`` and ``tA <= t1_out(u_H)``
   (:class:`OrderCaptureSet` evaluates only these two vehicle-1 times). The direction that safety
   relies on is elementary: outside ``Pre_L ∩ Pre_H`` the constant input ``u_L`` or ``u_H``
   avoids ``Bad`` against every vehicle-2 signal.

The times ``T(x)`` are computed in closed form. With constant input the speed obeys
``v̇ = c − k2 v²``, ``c = k1 u − k3``, until it saturates at a bound (then it is constant), or it
tends to the terminal speed ``sqrt(c / k2)`` when that lies inside ``[vmin, vmax]``. Speed as a
function of travelled distance: ``v² = v0² − (c − k2 v0²) expm1(−2 k2 Δp) / k2`` (``v0² + 2 c Δp``
when ``k2 = 0``); time as a function of distance: ``log1p`` / ``atan`` / ``expm1`` forms for
``c > 0``, ``c < 0``, ``c = 0`` (``2 Δp / (v0 + v)`` when ``k2 = 0``), all free of catastrophic
cancellation. Everything is in numba (``@njit(cache=True)``), vectorised over arrays of states.
Before a closed form is evaluated, each comparison is tried on cheap bounds of both times from
constant-acceleration comparison systems (``_time_bounds``; exact when ``k2 = 0``): the speed is
monotone under a constant input, so the acceleration stays between its values at the start and
at the bound it moves towards. The bounds only decide a comparison when they imply its outcome,
so the answer is that of the closed forms.

Tolerance (``hmhs.tolerances``): windows count as overlapping when they miss each other by at
most ``guard(t)``, so states on the boundary are captured (capture sets are closed, Def. 17).
The band is one-sided: rounding can only enlarge the computed set, never shrink it.

Domain: speeds must lie in ``[vmin, vmax]`` (a speed beyond a bound by at most the position guard
band is clipped onto it: rounding of a simulated speed at the bound); other speeds, non-finite
entries or wrong shapes raise ``StateError``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from hmhs.errors import ModelError, SetError, StateError, field_error
from hmhs.sets import Box, Set
from hmhs.tolerances import POSITION_ATOL, REL_TOL, TIME_ATOL

__all__ = [
    "LongitudinalDynamics",
    "OrderCaptureSet",
    "OrderPreSet",
    "TwoAgentGame",
    "advance",
    "occupancy_window",
    "order_pre",
    "order_pre_operator",
    "two_agent_vector_field",
]

_INF = math.inf


# ----------------------------------------------------------------------------------------------
# model
# ----------------------------------------------------------------------------------------------


def _finite(cls: type, field: str, value: object) -> float:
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
        Speed bounds, ``0 < vmin < vmax`` (``vmin > 0`` is the speed bound ``ζ`` of Prop. 15).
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
            object.__setattr__(self, name, _finite(ModelError, name, getattr(self, name)))
        if self.k1 <= 0:
            raise field_error(ModelError, "k1", "must be > 0", self.k1)
        if self.k2 < 0:
            raise field_error(ModelError, "k2", "must be >= 0", self.k2)
        if self.vmin <= 0:
            raise field_error(ModelError, "vmin", "must be > 0", self.vmin)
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

    def _params(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.k3, self.vmin, self.vmax)


def _interval(cls: type, field: str, value: object) -> tuple[float, float]:
    try:
        lo, hi = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise field_error(cls, field, "must be a pair (lo, hi)", value) from None
    lo = _finite(cls, f"{field}[0]", lo)
    hi = _finite(cls, f"{field}[1]", hi)
    if not lo < hi:
        raise field_error(cls, field, "must satisfy lo < hi", (lo, hi))
    return (lo, hi)


@dataclass(frozen=True)
class TwoAgentGame:
    """A two-agent game (Def. 22) satisfying the premises of Prop. 15.

    ``H = H1 ∥ H2``: vehicle 1 (no modes, input ``u ∈ [u_low, u_high]``), vehicle 2 (hidden
    modes, no input, its acceleration bounded per estimate), ``Bad = B1 × B2`` with
    ``B_i = {p_i ∈ conflict_i}`` (only the first coordinate of each agent is constrained).

    Parameters
    ----------
    agent1 : LongitudinalDynamics
        Vehicle 1 (controlled).
    u_low, u_high : float
        Input bounds ``U = [u_L, u_H]``, ``u_low < u_high``.
    conflict1 : (float, float)
        ``[L1, U1]``, ``L1 < U1``.
    agent2 : LongitudinalDynamics
        Vehicle 2 (its input is the acceleration signal).
    conflict2 : (float, float)
        ``[L2, U2]``, ``L2 < U2``.
    """

    agent1: LongitudinalDynamics
    u_low: float
    u_high: float
    conflict1: tuple[float, float]
    agent2: LongitudinalDynamics
    conflict2: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("agent1", "agent2"):
            if not isinstance(getattr(self, name), LongitudinalDynamics):
                raise field_error(
                    ModelError, name, "must be a LongitudinalDynamics", type(getattr(self, name))
                )
        object.__setattr__(self, "u_low", _finite(ModelError, "u_low", self.u_low))
        object.__setattr__(self, "u_high", _finite(ModelError, "u_high", self.u_high))
        if not self.u_low < self.u_high:
            raise field_error(ModelError, "u_high", f"must be > u_low = {self.u_low!r}", self.u_high)
        object.__setattr__(self, "conflict1", _interval(ModelError, "conflict1", self.conflict1))
        object.__setattr__(self, "conflict2", _interval(ModelError, "conflict2", self.conflict2))

    @property
    def unsafe(self) -> Box:
        """``Bad`` as a closed 4-D box over ``(p1, v1, p2, v2)``, velocities unconstrained."""
        (l1, u1), (l2, u2) = self.conflict1, self.conflict2
        return Box([l1, -np.inf, l2, -np.inf], [u1, np.inf, u2, np.inf])

    def _params(self) -> np.ndarray:
        """Packed parameters for the kernels (layout: see ``_G_*`` indices)."""
        return np.array(
            [
                *self.agent1._params(),
                *self.conflict1,
                *self.agent2._params(),
                *self.conflict2,
                self.u_low,
                self.u_high,
            ],
            dtype=np.float64,
        )


def two_agent_vector_field(
    agent1: LongitudinalDynamics, agent2: LongitudinalDynamics, offset: float
) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """Vector field ``f(x, u, d)`` of one mode of the two-agent game, for ``HiddenModeSystem``.

    ``x = (p1, v1, p2, v2)``; vehicle 1 gets the control ``u[..., 0]``, vehicle 2 the input
    ``offset + d[..., 0]`` (``offset = βq`` for the intersection's mode q); both saturated.
    """

    def field(x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        v1, v2 = x[..., 1], x[..., 3]
        a1 = agent1.rate(v1, np.asarray(u, dtype=float)[..., 0])
        a2 = agent2.rate(v2, offset + np.asarray(d, dtype=float)[..., 0])
        return np.stack(np.broadcast_arrays(v1, a1, v2, a2), axis=-1)

    return field


# parameter layout of TwoAgentGame._params
_G_A1 = 0  # k1, k2, k3, vmin, vmax of agent 1 at 0..4
_G_L1, _G_U1 = 5, 6
_G_A2 = 7  # agent 2 at 7..11
_G_L2, _G_U2 = 12, 13
_G_ULOW, _G_UHIGH = 14, 15


# ----------------------------------------------------------------------------------------------
# closed-form single-agent motion under a constant input (numba)
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _guard(t, atol, rtol):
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
def _time_to(c, k2, v0, vmin, vmax, dp):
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
        return dp / v0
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
    return ts + max(dp - dps, 0.0) / vb


@njit(cache=True)
def _state_after(c, k2, v0, vmin, vmax, t):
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
def _window(c, k2, v0, vmin, vmax, p0, lo, hi):
    """Occupancy window ``[t_in, t_out]`` of ``[lo, hi]``; ``(inf, -inf)`` if already past."""
    if p0 > hi:
        return _INF, -_INF
    return _time_to(c, k2, v0, vmin, vmax, lo - p0), _time_to(c, k2, v0, vmin, vmax, hi - p0)


# ----------------------------------------------------------------------------------------------
# input validation shared with the supervisor
# ----------------------------------------------------------------------------------------------


def _speed_slack(vmax: float) -> float:
    return POSITION_ATOL + REL_TOL * abs(vmax)


def _tol(game: TwoAgentGame) -> np.ndarray:
    """``[TIME_ATOL, REL_TOL, speed slack 1, speed slack 2]`` for the kernels."""
    return np.array(
        [TIME_ATOL, REL_TOL, _speed_slack(game.agent1.vmax), _speed_slack(game.agent2.vmax)]
    )


@njit(cache=True)
def _clip_speed(v, vmin, vmax, slack):
    """Clip ``v`` onto ``[vmin, vmax]`` within ``slack``; NaN if it is out of range or non-finite."""
    if not (v >= vmin - slack and v <= vmax + slack):
        return math.nan
    return min(max(v, vmin), vmax)


def _speed_error(field: str, dyn: LongitudinalDynamics, value: float) -> StateError:
    err = field_error(
        StateError,
        field,
        f"speed must be finite and in [vmin, vmax] = [{dyn.vmin!r}, {dyn.vmax!r}] (eq. (1)-(2))",
        float(value),
    )
    assert isinstance(err, StateError)
    return err


def _as_states(states: Any, field: str = "states") -> np.ndarray:
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise field_error(StateError, field, "must have shape (..., 4) = (p1, v1, p2, v2)", arr.shape)
    return arr


# ----------------------------------------------------------------------------------------------
# vectorised single-agent API
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _advance_kernel(prm, slack, p, v, u, dt, out_p, out_v):
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    for i in range(p.size):
        vi = _clip_speed(v[i], vmin, vmax, slack)
        if not (math.isfinite(p[i]) and math.isfinite(u[i]) and math.isfinite(dt[i])):
            return i, 1
        if math.isnan(vi):
            return i, 2
        if dt[i] < 0.0:
            return i, 3
        dp, vn = _state_after(k1 * u[i] - k3, k2, vi, vmin, vmax, dt[i])
        out_p[i] = p[i] + dp
        out_v[i] = vn
    return -1, 0


@njit(cache=True)
def _window_kernel(prm, slack, lo, hi, p, v, u, out_in, out_out):
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    for i in range(p.size):
        vi = _clip_speed(v[i], vmin, vmax, slack)
        if not (math.isfinite(p[i]) and math.isfinite(u[i])):
            return i, 1
        if math.isnan(vi):
            return i, 2
        a, b = _window(k1 * u[i] - k3, k2, vi, vmin, vmax, p[i], lo, hi)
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
        raise _speed_error("v", dyn, float(flat[1][idx]))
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
        np.array(dynamics._params()), _speed_slack(dynamics.vmax), *flat, out_p, out_v
    )
    if code:
        _raise_kernel(code, idx, ["p", "v", "u", "dt"], flat, dynamics)
    return out_p.reshape(shape), out_v.reshape(shape)


def occupancy_window(
    dynamics: LongitudinalDynamics, p: Any, v: Any, u: Any, lo: float, hi: float
) -> tuple[np.ndarray, np.ndarray]:
    """Times during which the agent under the constant input ``u`` is in ``[lo, hi]`` (exact).

    Since ``ṗ = v >= vmin > 0`` the position is strictly increasing, so the set of such times is
    the closed window ``[t_in, t_out]``: ``t_in = 0`` if already inside. If the agent is already
    past (``p > hi``) the window is empty and the sentinel ``(t_in, t_out) = (+inf, -inf)`` is
    returned (no NaN; every overlap test ``max(t_in, ·) <= min(t_out, ·)`` fails on it).

    Returns
    -------
    (t_in, t_out) : ndarray
        Arrays of the broadcast shape of ``p, v, u``.
    """
    lo, hi = _interval(StateError, "(lo, hi)", (lo, hi))
    shape, flat = _broadcast(p=p, v=v, u=u)
    t_in = np.empty_like(flat[0])
    t_out = np.empty_like(flat[0])
    idx, code = _window_kernel(
        np.array(dynamics._params()), _speed_slack(dynamics.vmax), lo, hi, *flat, t_in, t_out
    )
    if code:
        _raise_kernel(code, idx, ["p", "v", "u"], flat, dynamics)
    return t_in.reshape(shape), t_out.reshape(shape)


# ----------------------------------------------------------------------------------------------
# Pre kernels
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _vehicle2_window(g, p2, v2, a_low, a_high):  # used by the supervisor
    """``(tA, tB)``: vehicle 2 can be in ``[L2, U2]`` exactly at the times in ``[tA, tB]``."""
    k1, k2, k3, vmin, vmax = g[7], g[8], g[9], g[10], g[11]
    lo, hi = g[_G_L2], g[_G_U2]
    if p2 > hi:
        return _INF, -_INF
    t_a = _time_to(k1 * a_high - k3, k2, v2, vmin, vmax, lo - p2)
    t_b = _time_to(k1 * a_low - k3, k2, v2, vmin, vmax, hi - p2)
    return t_a, t_b


@njit(cache=True)
def _kin_time(a, v0, vb, dp):
    """Time to travel ``dp > 0`` at constant acceleration ``a`` from ``v0``, the speed held at
    ``vb`` once reached (``vb >= v0`` if ``a > 0``, ``vb <= v0`` if ``a < 0``)."""
    if a == 0.0:
        return dp / v0
    w = v0 * v0 + 2.0 * a * dp
    if (a > 0.0 and w < vb * vb) or (a < 0.0 and w > vb * vb):
        return 2.0 * dp / (v0 + math.sqrt(w))
    return (vb - v0) / a + (dp - (vb - v0) * (vb + v0) / (2.0 * a)) / vb


@njit(cache=True)
def _time_bounds(c, k2, v0, vmin, vmax, dp):
    """Bounds ``lo <= _time_to(...) <= hi`` from constant-acceleration comparison systems.

    Exact (``lo = hi``) when ``k2 = 0``. With drag, the speed is monotone under a constant
    input, so the acceleration ``c − k2 v²`` stays between its values at ``v0`` and at the bound
    the speed moves towards; the speeds of the two constant-acceleration systems (saturated at
    the same bound) bracket the true speed (comparison theorem), hence the times.
    """
    if dp <= 0.0:
        return 0.0, 0.0
    if k2 == 0.0:
        t = _time_to(c, k2, v0, vmin, vmax, dp)
        return t, t
    g0 = c - k2 * v0 * v0
    if g0 >= 0.0:
        if g0 == 0.0 or v0 >= vmax:
            t = dp / v0
            return t, t
        a_lo = c - k2 * vmax * vmax  # acceleration at vmax: the smallest one on [v0, vmax]
        hi = _kin_time(a_lo, v0, vmax, dp) if a_lo > 0.0 else dp / v0
        return _kin_time(g0, v0, vmax, dp), hi
    if v0 <= vmin:
        t = dp / v0
        return t, t
    a_hi = c - k2 * vmin * vmin  # acceleration at vmin: the largest one on [vmin, v0]
    lo = _kin_time(a_hi, v0, vmin, dp) if a_hi < 0.0 else dp / v0
    return lo, _kin_time(g0, v0, vmin, dp)


@njit(cache=True)
def _before(c1, k21, v1, vmin1, vmax1, dp1, c2, k22, v2, vmin2, vmax2, dp2, atol, rtol):
    """``T1(dp1) <= T2(dp2) + guard(T2(dp2))``, evaluating the closed-form times only when the
    bounds of ``_time_bounds`` do not decide it (exact implications: ``guard`` is nondecreasing
    in ``t``)."""
    lo1, hi1 = _time_bounds(c1, k21, v1, vmin1, vmax1, dp1)
    lo2, hi2 = _time_bounds(c2, k22, v2, vmin2, vmax2, dp2)
    if lo1 > hi2 + _guard(hi2, atol, rtol):
        return False
    if hi1 <= lo2 + _guard(lo2, atol, rtol):
        return True
    # lo == hi means the bound is the exact time already (k2 = 0 or constant speed)
    t2 = lo2 if lo2 == hi2 else _time_to(c2, k22, v2, vmin2, vmax2, dp2)
    thr = t2 + _guard(t2, atol, rtol)
    if lo1 > thr:
        return False
    if hi1 <= thr:
        return True
    return _time_to(c1, k21, v1, vmin1, vmax1, dp1) <= thr


@njit(cache=True)
def _pre_kernel(g, tol, u_in, u_out, a_low, a_high, states, out):
    """Membership in ``{t1_in(u_in) <= tB} ∩ {tA <= t1_out(u_out)}``, one state per row.

    ``u_in = u_out = u`` gives ``Pre_u``; ``u_in = u_L, u_out = u_H`` gives ``Pre_L ∩ Pre_H``
    (module docstring, step 5). Each comparison carries the guard of its right-hand side.
    Returns ``(row, code)`` of the first invalid state, or (-1, 0).
    """
    k1, k2, k3, vmin, vmax = g[0], g[1], g[2], g[3], g[4]
    q1, q2, q3, vmin2, vmax2 = g[7], g[8], g[9], g[10], g[11]
    atol, rtol, slack1, slack2 = tol[0], tol[1], tol[2], tol[3]
    c_in = k1 * u_in - k3
    c_out = k1 * u_out - k3
    c_low = q1 * a_low - q3
    c_high = q1 * a_high - q3
    lo1, hi1 = g[_G_L1], g[_G_U1]
    lo2, hi2 = g[_G_L2], g[_G_U2]
    for i in range(states.shape[0]):
        p1 = states[i, 0]
        p2 = states[i, 2]
        v1 = _clip_speed(states[i, 1], vmin, vmax, slack1)
        v2 = _clip_speed(states[i, 3], vmin2, vmax2, slack2)
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return i, 1
        if math.isnan(v1):
            return i, 2
        if math.isnan(v2):
            return i, 3
        if p1 > hi1 or p2 > hi2:
            out[i] = False  # a vehicle already past its conflict interval never enters again
            continue
        # t1_in <= tB: vehicle 1 (u_in) reaches L1 no later than vehicle 2 (a_low) leaves U2
        if not _before(c_in, k2, v1, vmin, vmax, lo1 - p1,
                       c_low, q2, v2, vmin2, vmax2, hi2 - p2, atol, rtol):
            out[i] = False
            continue
        # tA <= t1_out: vehicle 2 (a_high) reaches L2 no later than vehicle 1 (u_out) leaves U1
        out[i] = _before(c_high, q2, v2, vmin2, vmax2, lo2 - p2,
                         c_out, k2, v1, vmin, vmax, hi1 - p1, atol, rtol)
    return -1, 0


def _run_pre(game: TwoAgentGame, u_in: float, u_out: float, accel: tuple[float, float],
             states: Any) -> np.ndarray:
    arr = _as_states(states)
    shape = arr.shape[:-1]
    flat = np.ascontiguousarray(arr.reshape(-1, 4))
    out = np.empty(flat.shape[0], dtype=np.bool_)
    idx, code = _pre_kernel(
        game._params(),
        _tol(game),
        u_in,
        u_out,
        accel[0],
        accel[1],
        flat,
        out,
    )
    if code == 1:
        col = 0 if not math.isfinite(flat[idx, 0]) else 2
        raise field_error(StateError, f"states[..., {col}]", "must be finite", float(flat[idx, col]))
    if code == 2:
        raise _speed_error("states[..., 1]", game.agent1, float(flat[idx, 1]))
    if code == 3:
        raise _speed_error("states[..., 3]", game.agent2, float(flat[idx, 3]))
    return out.reshape(shape)


def _accel_pair(value: object, field: str = "accel") -> tuple[float, float]:
    try:
        lo, hi = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise field_error(ModelError, field, "must be a pair (a_low, a_high)", value) from None
    lo = _finite(ModelError, f"{field}[0]", lo)
    hi = _finite(ModelError, f"{field}[1]", hi)
    if lo > hi:
        raise field_error(ModelError, field, "must satisfy a_low <= a_high", (lo, hi))
    return (lo, hi)


# ----------------------------------------------------------------------------------------------
# sets
# ----------------------------------------------------------------------------------------------


class OrderPreSet(Set):
    """``Pre(q̂, Bad)_u`` of Prop. 15 for a constant vehicle-1 input ``u``.

    The states from which SOME vehicle-2 acceleration signal with values in
    ``accel = (a_low, a_high)`` brings the system into ``Bad`` while vehicle 1 applies ``u``
    (exact; module docstring). Closed: boundary states are members.

    Parameters
    ----------
    game : TwoAgentGame
    u : float
        Constant vehicle-1 input, in ``[u_low, u_high]``.
    accel : (float, float)
        Vehicle-2 acceleration bounds ``(a_low, a_high)`` of the estimate, ``a_low <= a_high``.
    """

    def __init__(self, game: TwoAgentGame, u: float, accel: tuple[float, float]) -> None:
        if not isinstance(game, TwoAgentGame):
            raise field_error(ModelError, "game", "must be a TwoAgentGame", type(game).__name__)
        u = _finite(ModelError, "u", u)
        if not game.u_low <= u <= game.u_high:
            raise field_error(
                ModelError, "u", f"must lie in [u_low, u_high] = [{game.u_low}, {game.u_high}]", u
            )
        self._game = game
        self._u = u
        self._accel = _accel_pair(accel)

    @property
    def game(self) -> TwoAgentGame:
        return self._game

    @property
    def u(self) -> float:
        return self._u

    @property
    def accel(self) -> tuple[float, float]:
        return self._accel

    @property
    def dim(self) -> int:
        return 4

    def contains(self, points: Any) -> np.ndarray:
        """Membership of states ``(..., 4) = (p1, v1, p2, v2)``; bool array of shape ``(...)``."""
        return _run_pre(self._game, self._u, self._u, self._accel, points)

    def is_empty(self) -> bool:
        """Never empty: it contains ``Bad`` (Prop. 5 (i)) at every admissible speed."""
        return False

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        # Prop. 5 (iv): a smaller acceleration interval gives a subset (same game and input)
        if (
            isinstance(other, OrderPreSet)
            and other._game == self._game
            and other._u == self._u
            and other._accel[0] <= self._accel[0]
            and self._accel[1] <= other._accel[1]
        ):
            return (True, None)
        return None

    def __repr__(self) -> str:
        return f"OrderPreSet(u={self._u!r}, accel={self._accel!r})"


class OrderCaptureSet(Set):
    """``Pre(q̂, Bad) = Pre(q̂, Bad)_L ∩ Pre(q̂, Bad)_H`` (Prop. 15).

    With Lemma 1 this is the mode-dependent capture set ``Ĉ_q̂`` when ``accel`` is the
    acceleration range of ``Reach(q̂)``. ``contains`` is one fused kernel (two vehicle-1 times,
    module docstring step 5) and equals ``pre_low.contains & pre_high.contains``.
    """

    def __init__(self, pre_low: OrderPreSet, pre_high: OrderPreSet) -> None:
        for name, s in (("pre_low", pre_low), ("pre_high", pre_high)):
            if not isinstance(s, OrderPreSet):
                raise field_error(SetError, name, "must be an OrderPreSet", type(s).__name__)
        if pre_low.game != pre_high.game or pre_low.accel != pre_high.accel:
            raise field_error(
                SetError, "pre_high", "must have the game and accel bounds of pre_low", pre_high
            )
        if pre_low.u > pre_high.u:
            raise field_error(SetError, "pre_high.u", f"must be >= pre_low.u = {pre_low.u}",
                              pre_high.u)
        self._low = pre_low
        self._high = pre_high

    @property
    def pre_low(self) -> OrderPreSet:
        return self._low

    @property
    def pre_high(self) -> OrderPreSet:
        return self._high

    @property
    def game(self) -> TwoAgentGame:
        return self._low.game

    @property
    def accel(self) -> tuple[float, float]:
        return self._low.accel

    @property
    def dim(self) -> int:
        return 4

    def contains(self, points: Any) -> np.ndarray:
        """Membership of states ``(..., 4)`` in ``Pre_L ∩ Pre_H``; bool array of shape ``(...)``."""
        return _run_pre(self.game, self._low.u, self._high.u, self.accel, points)

    def is_empty(self) -> bool:
        """Never empty: it contains ``Bad`` (Prop. 5 (i)) at every admissible speed."""
        return False

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        # Prop. 5 (iv): same game and inputs, nested acceleration intervals
        if (
            isinstance(other, OrderCaptureSet)
            and other.game == self.game
            and other._low.u == self._low.u
            and other._high.u == self._high.u
            and other.accel[0] <= self.accel[0]
            and self.accel[1] <= other.accel[1]
        ):
            return (True, None)
        return None

    def __repr__(self) -> str:
        return f"OrderCaptureSet(u=({self._low.u!r}, {self._high.u!r}), accel={self.accel!r})"


def order_pre(game: TwoAgentGame, accel_low: float, accel_high: float) -> OrderCaptureSet:
    """``Pre(q̂, Bad)`` for vehicle-2 accelerations in ``[accel_low, accel_high]`` (Prop. 15)."""
    accel = _accel_pair((accel_low, accel_high), "(accel_low, accel_high)")
    return OrderCaptureSet(
        OrderPreSet(game, game.u_low, accel), OrderPreSet(game, game.u_high, accel)
    )


def order_pre_operator(
    game: TwoAgentGame, accel_of_modes: Callable[[frozenset[str]], tuple[float, float]]
) -> Callable[[frozenset[str], Set], Set]:
    """A ``pre(modes, target)`` callable for ``hmhs.capture`` (use ``method="lemma1"``).

    Exact only for ``target == game.unsafe``: with Lemma 1, ``Ĉ_q̂ = Pre(Reach(q̂), Bad)``
    needs nothing else. Any other target raises ``SetError`` (the extremal-trajectory argument of
    Prop. 15 requires ``Bad = B1 × B2``).

    Parameters
    ----------
    game : TwoAgentGame
    accel_of_modes : callable
        ``modes -> (a_low, a_high)``, the vehicle-2 acceleration range of the mode set (e.g.
        ``(min βq − d̄, max βq + d̄)`` over ``q ∈ modes``).
    """
    unsafe = game.unsafe
    cache: dict[frozenset[str], OrderCaptureSet] = {}

    def pre(modes: frozenset[str], target: Set) -> Set:
        if not (target is unsafe or (isinstance(target, Box) and target == unsafe)):
            raise field_error(
                SetError,
                "target",
                "order_pre_operator is exact only for target == game.unsafe (Prop. 15 with "
                "Lemma 1); use capture_sets(..., method='lemma1')",
                type(target).__name__,
            )
        key = frozenset(modes)
        if key not in cache:
            lo, hi = _accel_pair(accel_of_modes(key), f"accel_of_modes({sorted(key)})")
            cache[key] = order_pre(game, lo, hi)
        return cache[key]

    return pre
