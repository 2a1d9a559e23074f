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

The times ``T(x)`` are the closed forms of :mod:`hmhs.kinematics`, in numba, vectorised over
arrays of states. Before a closed form is evaluated, each comparison is tried on cheap bounds of
both times from constant-acceleration comparison systems (``kinematics.time_before``); the bounds
only decide a comparison when they imply its outcome.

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

from hmhs._jit import njit
from hmhs.errors import ModelError, SetError, StateError, field_error
from hmhs.kinematics import (
    LongitudinalDynamics,
    advance,
    check_accel_bounds,
    check_finite,
    check_interval,
    clip_speed,
    kernel_tolerances,
    nb_guard,
    occupancy_window,
    speed_error,
    time_before,
    time_bounds,
    time_bounds_sel,
    time_to,
)
from hmhs.sets import Box, Set

# compatibility aliases (kinematics moved to hmhs.kinematics; old private names kept for callers)
_guard, _time_to, _time_bounds = nb_guard, time_to, time_bounds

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
            if getattr(self, name).vmin <= 0:
                raise field_error(
                    ModelError, f"{name}.vmin",
                    "must be > 0 for Prop. 15 (speed bound ζ > 0); stopping vehicles: hmhs.scene",
                    getattr(self, name).vmin,
                )
        object.__setattr__(self, "u_low", check_finite(ModelError, "u_low", self.u_low))
        object.__setattr__(self, "u_high", check_finite(ModelError, "u_high", self.u_high))
        if not self.u_low < self.u_high:
            raise field_error(ModelError, "u_high", f"must be > u_low = {self.u_low!r}", self.u_high)
        object.__setattr__(self, "conflict1", check_interval(ModelError, "conflict1", self.conflict1))
        object.__setattr__(self, "conflict2", check_interval(ModelError, "conflict2", self.conflict2))

    @property
    def unsafe(self) -> Box:
        """``Bad`` as a closed 4-D box over ``(p1, v1, p2, v2)``, velocities unconstrained."""
        (l1, u1), (l2, u2) = self.conflict1, self.conflict2
        return Box([l1, -np.inf, l2, -np.inf], [u1, np.inf, u2, np.inf])

    def kernel_params(self) -> np.ndarray:
        """Packed parameters for the kernels (layout: the ``_G_*`` indices of this module, its one
        owner)."""
        return np.array(
            [
                *self.agent1.params,
                *self.conflict1,
                *self.agent2.params,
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


# parameter layout of TwoAgentGame.kernel_params
_G_A1 = 0  # k1, k2, k3, vmin, vmax of agent 1 at 0..4
_G_L1, _G_U1 = 5, 6
_G_A2 = 7  # agent 2 at 7..11
_G_L2, _G_U2 = 12, 13
_G_ULOW, _G_UHIGH = 14, 15


# ----------------------------------------------------------------------------------------------
# Pre kernels
# ----------------------------------------------------------------------------------------------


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
        v1 = clip_speed(states[i, 1], vmin, vmax, slack1)
        v2 = clip_speed(states[i, 3], vmin2, vmax2, slack2)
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
        if not time_before(c_in, k2, v1, vmin, vmax, lo1 - p1,
                       c_low, q2, v2, vmin2, vmax2, hi2 - p2, atol, rtol):
            out[i] = False
            continue
        # tA <= t1_out: vehicle 2 (a_high) reaches L2 no later than vehicle 1 (u_out) leaves U1
        out[i] = time_before(c_high, q2, v2, vmin2, vmax2, lo2 - p2,
                         c_out, k2, v1, vmin, vmax, hi1 - p1, atol, rtol)
    return -1, 0


@njit(cache=True)
def _before_from_bounds(lo1, hi1, lo2, hi2, c1, k21, v1, vmin1, vmax1, dp1, c2, k22, v2, vmin2,
                        vmax2, dp2, atol, rtol):
    """:func:`hmhs.kinematics.time_before` from the ``time_bounds`` of both times, computed
    by the caller (the same comparisons in the same order)."""
    if lo1 > hi2 + nb_guard(hi2, atol, rtol):
        return False
    if hi1 <= lo2 + nb_guard(lo2, atol, rtol):
        return True
    t2 = lo2 if lo2 == hi2 else time_to(c2, k22, v2, vmin2, vmax2, dp2)
    thr = t2 + nb_guard(t2, atol, rtol)
    if lo1 > thr:
        return False
    if hi1 <= thr:
        return True
    return time_to(c1, k21, v1, vmin1, vmax1, dp1) <= thr


@njit(cache=True)
def _pre_kernel_fast(g, tol, u_in, u_out, a_low, a_high, states, out):
    """:func:`_pre_kernel` with the time bounds of both comparisons computed before either is
    made (independent closed forms the processor overlaps; the second comparison's are wasted
    only where the first one is false): the same comparisons on the same values, the same
    outcome on every state. The reference kernel is kept for tests/test_plans_kernels.py."""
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
        v1 = clip_speed(states[i, 1], vmin, vmax, slack1)
        v2 = clip_speed(states[i, 3], vmin2, vmax2, slack2)
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return i, 1
        if math.isnan(v1):
            return i, 2
        if math.isnan(v2):
            return i, 3
        if p1 > hi1 or p2 > hi2:
            out[i] = False  # a vehicle past its interval never enters again
            continue
        d_in, d_b, d_a, d_out = lo1 - p1, hi2 - p2, lo2 - p2, hi1 - p1
        a_lo, a_hi = time_bounds_sel(c_in, k2, v1, vmin, vmax, d_in)
        b_lo, b_hi = time_bounds_sel(c_low, q2, v2, vmin2, vmax2, d_b)
        c_lo, c_hi = time_bounds_sel(c_high, q2, v2, vmin2, vmax2, d_a)
        e_lo, e_hi = time_bounds_sel(c_out, k2, v1, vmin, vmax, d_out)
        # the first two comparisons of each time_before; out = A and B is decided by them
        # unless neither is false and one is undecided (then the reference's full path)
        f_a = a_lo > b_hi + nb_guard(b_hi, atol, rtol)
        t_a = a_hi <= b_lo + nb_guard(b_lo, atol, rtol)
        f_b = c_lo > e_hi + nb_guard(e_hi, atol, rtol)
        t_b = c_hi <= e_lo + nb_guard(e_lo, atol, rtol)
        if f_a | f_b | (t_a & t_b):
            out[i] = not (f_a | f_b)
            continue
        if not _before_from_bounds(a_lo, a_hi, b_lo, b_hi, c_in, k2, v1, vmin, vmax, d_in,
                                   c_low, q2, v2, vmin2, vmax2, d_b, atol, rtol):
            out[i] = False
            continue
        out[i] = _before_from_bounds(c_lo, c_hi, e_lo, e_hi, c_high, q2, v2, vmin2, vmax2, d_a,
                                     c_out, k2, v1, vmin, vmax, d_out, atol, rtol)
    return -1, 0


def _as_states(states: Any, field: str = "states") -> np.ndarray:
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise field_error(StateError, field, "must have shape (..., 4) = (p1, v1, p2, v2)", arr.shape)
    return arr


def _tol(game: TwoAgentGame) -> np.ndarray:
    """``[TIME_ATOL, REL_TOL, speed slack 1, speed slack 2]`` for the kernels."""
    return kernel_tolerances(game.agent1, game.agent2)


def _run_pre(game: TwoAgentGame, u_in: float, u_out: float, accel: tuple[float, float],
             states: Any) -> np.ndarray:
    arr = _as_states(states)
    shape = arr.shape[:-1]
    flat = np.ascontiguousarray(arr.reshape(-1, 4))
    out = np.empty(flat.shape[0], dtype=np.bool_)
    idx, code = _pre_kernel_fast(
        game.kernel_params(),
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
        raise speed_error("states[..., 1]", game.agent1, float(flat[idx, 1]))
    if code == 3:
        raise speed_error("states[..., 3]", game.agent2, float(flat[idx, 3]))
    return out.reshape(shape)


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
        u = check_finite(ModelError, "u", u)
        if not game.u_low <= u <= game.u_high:
            raise field_error(
                ModelError, "u", f"must lie in [u_low, u_high] = [{game.u_low}, {game.u_high}]", u
            )
        self._game = game
        self._u = u
        self._accel = check_accel_bounds(accel)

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
    accel = check_accel_bounds((accel_low, accel_high), "(accel_low, accel_high)")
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
            lo, hi = check_accel_bounds(accel_of_modes(key), f"accel_of_modes({sorted(key)})")
            cache[key] = order_pre(game, lo, hi)
        return cache[key]

    return pre
