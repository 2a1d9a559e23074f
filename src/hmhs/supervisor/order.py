"""Sampled-time least-restrictive supervisor for two-agent order-preserving games.

Eq. (3)-(4), Thm. 2 and Prop. 15, made exact for a zero-order-hold controller with step ``dt``.

Admissible inputs
-----------------
At a sampling instant with state ``x`` and estimate ``q̂`` (vehicle-2 accelerations in
``[a_low, a_high]``, the range of ``Reach(q̂)``, Lemma 1), an input ``u`` is *admissible* iff

* plan AFTER: "apply ``u`` for ``dt``, then ``u_low`` forever" is collision-free against every
  vehicle-2 signal, or
* plan BEFORE: "apply ``u`` for ``dt``, then ``u_high`` forever" is.

Both plans are piecewise-constant-input trajectories of vehicle 1; their occupancy windows of
``[L1, U1]`` are computed exactly (``advance`` for ``dt``, then the constant-input window from the
advanced state, offset by ``dt``; if vehicle 1 reaches a zone boundary during the step the
crossing time inside the step is used). Vehicle 2's extremal window ``[tA, tB]`` (the times it
can be in ``[L2, U2]``, :mod:`hmhs.pre.order`) does not depend on ``u``. A plan is collision-free
iff vehicle 1 enters after ``tB`` (AFTER) or leaves before ``tA`` (BEFORE). This is equivalent to
"for every disturbance during the step the post-step state lies outside ``Pre_L`` (resp.
``Pre_H``), and no collision happens inside the step".

By order preservation vehicle 1's crossing times are nonincreasing in ``u``, so the AFTER set is
a down-set ``[u_low, u*]`` and the BEFORE set an up-set ``[u**, u_high]``; the admissible set is
``[u_low, u*] ∪ [u**, u_high]`` (either part possibly empty). The thresholds are found by
bisection to ``REL_TOL · (u_high − u_low)``, always ending on the admissible side.

Guarantee
---------
Assume (a) the estimate is correct (the true mode is in ``q̂``, Def. 10 (i)), (b) vehicle 2's
acceleration stays in the bounds given for the current estimate, (c) the estimate only moves to
estimates whose bounds are contained in the current ones (``R̂(q̂, y) ⊆ Reach(q̂)``, Def. 10
(ii)), so ``Ĉ`` only shrinks, (d) ``dt`` is any positive value and the supervisor's input is held
over each step. Then from any state outside the current capture set ``Ĉ_q̂ = Pre_L ∩ Pre_H`` no
disturbance and no mode sequence produces a collision, at the sampling instants or between them.
Proof: outside ``Ĉ_q̂`` the constant plan ``u_low`` (if ``x ∉ Pre_L``) or ``u_high`` (if
``x ∉ Pre_H``) is collision-free, and it is one of the two plans for ``u = u_low`` (resp.
``u_high``), so an admissible input exists. An admissible input leaves, after the step, a
collision-free constant plan from the post-step state (the continuation of the chosen plan), so
the post-step state is outside ``Ĉ`` again, also for the smaller capture set of a refined
estimate; induction over the steps.

Decisions and eq. (4)
---------------------
The driver's ``u_d`` passes unchanged iff it is admissible. Otherwise the admissible input
nearest to ``u_d`` is returned (``u*`` or ``u**``; ties to ``u*``, braking). When no input is
admissible (the state is already in ``Ĉ_q̂``, which the guarantee excludes for correct starts),
the fallback is eq. (4)'s bang-bang: ``u_low`` if the AFTER separation ``t1_in(u_low) − tB`` is at
least the BEFORE separation ``tA − t1_out(u_high)``, else ``u_high`` (so ``u_L`` on ``∂Pre_L``,
``u_H`` on ``∂Pre_H``, ``u_L`` on both). ``overridden`` is True iff ``u_d`` was not admissible.

Tolerance: a plan is accepted only when it clears the capture-set test of
:mod:`hmhs.pre.order` by a second guard band (``2 · guard(t)``), so that recomputing the windows
from the post-step state (different rounding) still finds it outside ``Ĉ``; the bands are the
``hmhs.tolerances`` ones (about 1e-9 s), no dynamic margin is added. Consequently, within about
one guard band outside ``∂Ĉ_q̂`` (e.g. one ulp outside) no plan may clear the doubled band, and the
eq. (4) fallback decides; tests check that it keeps such boundary states outside ``Ĉ``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hmhs._jit import njit
from hmhs.errors import EstimatorError, ModelError, StateError, field_error
from hmhs.kinematics import (
    band_window,
    check_accel_bounds,
    check_finite,
    clip_speed,
    kernel_tolerances,
    nb_guard,
    speed_error,
    state_after,
    time_to,
)
from hmhs.pre.order import OrderCaptureSet, TwoAgentGame, order_pre

__all__ = ["OrderSupervisor", "SupervisorDecision"]


@dataclass(frozen=True)
class SupervisorDecision:
    """One supervisor decision: the input to hold for the step, and whether ``u_d`` was refused.

    Every supervisor's decision is one (``PlanDecision`` adds the plan's margin, ``GridDecision``
    whether the input is certified and the time left of a committed plan).
    """

    u: float
    overridden: bool


@runtime_checkable
class Supervisor(Protocol):
    """What every least-restrictive supervisor of the library offers (eq. (3)-(4)): one decision
    from the estimate, the (sampled) state and the desired input.

    ``estimate`` is the estimator's output (a set of modes; for a scene, one per agent), ``state``
    the sampled state; the result's ``u`` is ``u_desired`` unless that input would leave the
    complement of the capture set, when ``overridden`` is True. Implemented by
    ``OrderSupervisor`` (Prop. 15), ``PlanSupervisor`` (plan families), ``GridSupervisor``
    (grid capture sets) and the RSS baseline ``hmhs.integrations.rss.RssSupervisor``.
    """

    def decide(self, estimate: Any, state: Any, u_desired: Any) -> SupervisorDecision: ...


# ----------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _plan_time(g, p1, v1, u, dt, u_cont, x):
    """First time vehicle 1 reaches ``x`` under "``u`` for ``dt``, then ``u_cont`` forever"."""
    k1, k2, k3, vmin, vmax = g[0], g[1], g[2], g[3], g[4]
    rel = x - p1
    c = k1 * u - k3
    t = time_to(c, k2, v1, vmin, vmax, rel)
    if t <= dt:
        return t
    dp, vn = state_after(c, k2, v1, vmin, vmax, dt)
    return dt + time_to(k1 * u_cont - k3, k2, vn, vmin, vmax, rel - dp)


@njit(cache=True)
def _after_ok(g, atol, rtol, p1, v1, u, dt, t_b):
    """Plan AFTER (``u`` then ``u_low``) enters ``[L1, U1]`` after vehicle 2's latest exit."""
    e1 = _plan_time(g, p1, v1, u, dt, g[14], g[5])
    return e1 > t_b + 2.0 * nb_guard(t_b, atol, rtol)


@njit(cache=True)
def _before_ok(g, atol, rtol, p1, v1, u, dt, t_a):
    """Plan BEFORE (``u`` then ``u_high``) leaves ``[L1, U1]`` before vehicle 2's arrival."""
    f1 = _plan_time(g, p1, v1, u, dt, g[15], g[6])
    return t_a > f1 + 2.0 * nb_guard(f1, atol, rtol)


@njit(cache=True)
def _plan_ok(after, g, atol, rtol, p1, v1, u, dt, t):
    """Plan AFTER (``t = tB``) or plan BEFORE (``t = tA``) is collision-free with input ``u``."""
    if after:
        return _after_ok(g, atol, rtol, p1, v1, u, dt, t)
    return _before_ok(g, atol, rtol, p1, v1, u, dt, t)


@njit(cache=True)
def _last_ok(after, g, atol, rtol, p1, v1, dt, t, good, bad, res):
    """Bisect between an admissible input ``good`` and an inadmissible ``bad`` (monotone in ``u``
    by order preservation); return the admissible end, within ``res`` of the threshold."""
    while abs(bad - good) > res:
        mid = 0.5 * (good + bad)
        if mid == good or mid == bad:
            break
        if _plan_ok(after, g, atol, rtol, p1, v1, mid, dt, t):
            good = mid
        else:
            bad = mid
    return good


@njit(cache=True)
def threshold_kernel(g, atol, rtol, p1a, v1a, p1b, v1b, dt, t_a, t_b):
    """``(has_after, u_star, has_before, u_2star)``: admissible set ``[u_L,u*] ∪ [u**,u_H]``.

    ``(p1a, v1a)`` is vehicle 1's state for plan AFTER, ``(p1b, v1b)`` for plan BEFORE: the same
    state for an exact measurement; the worst corners of the consistent box under measurement
    errors (``hmhs.supervisor.robust``).
    """
    ul, uh = g[14], g[15]
    res = rtol * (uh - ul)
    has_after = _plan_ok(True, g, atol, rtol, p1a, v1a, ul, dt, t_b)
    u_star = ul
    if has_after:
        if _plan_ok(True, g, atol, rtol, p1a, v1a, uh, dt, t_b):
            u_star = uh
        else:
            u_star = _last_ok(True, g, atol, rtol, p1a, v1a, dt, t_b, ul, uh, res)
    has_before = _plan_ok(False, g, atol, rtol, p1b, v1b, uh, dt, t_a)
    u_2star = uh
    if has_before:
        if _plan_ok(False, g, atol, rtol, p1b, v1b, ul, dt, t_a):
            u_2star = ul
        else:
            u_2star = _last_ok(False, g, atol, rtol, p1b, v1b, dt, t_a, uh, ul, res)
    return has_after, u_star, has_before, u_2star


@njit(cache=True)
def _validate(g, tol, p1, v1, p2, v2):
    """Clipped speeds and an error code (0 ok, 1 non-finite position, 2/3 speed 1/2)."""
    v1c = clip_speed(v1, g[3], g[4], tol[2])
    v2c = clip_speed(v2, g[10], g[11], tol[3])
    if not (math.isfinite(p1) and math.isfinite(p2)):
        return v1c, v2c, 1
    if math.isnan(v1c):
        return v1c, v2c, 2
    if math.isnan(v2c):
        return v1c, v2c, 3
    return v1c, v2c, 0


@njit(cache=True)
def _decide_one(g, tol, dt, a_low, a_high, p1, v1, p2, v2, ud):
    """``(u, overridden, code)`` for one state; ``code`` != 0 flags invalid input."""
    v1, v2, code = _validate(g, tol, p1, v1, p2, v2)
    if code != 0:
        return math.nan, False, code
    ul, uh = g[14], g[15]
    if not (ud >= ul and ud <= uh):
        return math.nan, False, 4
    if p1 > g[6] or p2 > g[13]:
        return ud, False, 0  # one vehicle is past its conflict interval: no collision possible
    t_a, t_b = band_window(g[7:12], p2, v2, g[12], g[13], a_low, a_high)
    u, o, _ = decide_windows_kernel(g, tol, dt, p1, v1, p1, v1, t_a, t_b, ud)
    return u, o, 0


@njit(cache=True)
def decide_windows_kernel(g, tol, dt, p1a, v1a, p1b, v1b, t_a, t_b, ud):
    """``(u, overridden, feasible)`` from vehicle 2's window ``[tA, tB]``; plan AFTER is judged
    from vehicle 1's state ``(p1a, v1a)``, plan BEFORE from ``(p1b, v1b)`` (see
    :func:`threshold_kernel`); ``feasible``: some input is admissible (False: the eq. (4) fallback)."""
    atol, rtol = tol[0], tol[1]
    ul, uh = g[14], g[15]
    if _after_ok(g, atol, rtol, p1a, v1a, ud, dt, t_b) or _before_ok(
        g, atol, rtol, p1b, v1b, ud, dt, t_a
    ):
        return ud, False, True
    has_after, u_star, has_before, u_2star = threshold_kernel(
        g, atol, rtol, p1a, v1a, p1b, v1b, dt, t_a, t_b
    )
    if has_after and has_before:
        # ud lies strictly between u* and u** (it is not admissible)
        if ud - u_star <= u_2star - ud:
            return u_star, True, True
        return u_2star, True, True
    if has_after:
        return u_star, True, True
    if has_before:
        return u_2star, True, True
    # no admissible input (x ∈ Ĉ): eq. (4) bang-bang, the input with the larger time separation
    sep_after = _plan_time(g, p1a, v1a, ul, dt, ul, g[5]) - t_b
    sep_before = t_a - _plan_time(g, p1b, v1b, uh, dt, uh, g[6])
    if sep_after >= sep_before:
        return ul, True, False
    return uh, True, False


@njit(cache=True)
def _decide_batch(g, tol, dt, accel, idx, states, ud, out_u, out_o):
    m = accel.shape[0]
    for i in range(states.shape[0]):
        j = idx[i]
        if j < 0 or j >= m:
            return i, 5
        u, o, code = _decide_one(
            g, tol, dt, accel[j, 0], accel[j, 1],
            states[i, 0], states[i, 1], states[i, 2], states[i, 3], ud[i],
        )
        if code != 0:
            return i, code
        out_u[i] = u
        out_o[i] = o
    return -1, 0


@njit(cache=True)
def _admissible_one(g, tol, dt, a_low, a_high, p1, v1, p2, v2):
    v1, v2, code = _validate(g, tol, p1, v1, p2, v2)
    if code != 0:
        return False, 0.0, False, 0.0, code
    ul, uh = g[14], g[15]
    if p1 > g[6] or p2 > g[13]:
        return True, uh, True, ul, 0
    t_a, t_b = band_window(g[7:12], p2, v2, g[12], g[13], a_low, a_high)
    has_after, u_star, has_before, u_2star = threshold_kernel(
        g, tol[0], tol[1], p1, v1, p1, v1, dt, t_a, t_b
    )
    return has_after, u_star, has_before, u_2star, 0


# ----------------------------------------------------------------------------------------------
# API
# ----------------------------------------------------------------------------------------------


class OrderSupervisor:
    """Sampled-time least-restrictive supervisor (eq. (3)-(4), Thm. 2, Prop. 15).

    See the module docstring for the admissible set, the guarantee and its assumptions.

    Parameters
    ----------
    game : TwoAgentGame
    accel_bounds : mapping frozenset[str] -> (a_low, a_high)
        Vehicle-2 acceleration bounds per estimate. Pass those of ``Reach(q̂)`` (Lemma 1), so
        that the capture set of each estimate is ``Ĉ_q̂``.
    dt : float
        Sampling period of the zero-order hold, ``> 0``.
    """

    def __init__(
        self,
        game: TwoAgentGame,
        accel_bounds: Mapping[frozenset[str], tuple[float, float]],
        dt: float,
    ) -> None:
        if not isinstance(game, TwoAgentGame):
            raise field_error(ModelError, "game", "must be a TwoAgentGame", type(game).__name__)
        dt = check_finite(ModelError, "dt", dt)
        if dt <= 0:
            raise field_error(ModelError, "dt", "must be > 0", dt)
        if not isinstance(accel_bounds, Mapping) or not accel_bounds:
            raise field_error(
                ModelError, "accel_bounds", "must be a non-empty mapping estimate -> (lo, hi)",
                type(accel_bounds).__name__,
            )
        estimates: list[frozenset[str]] = []
        rows: list[tuple[float, float]] = []
        for key, value in accel_bounds.items():
            if isinstance(key, str) or not isinstance(key, Iterable):
                raise field_error(ModelError, "accel_bounds", "keys must be sets of modes", key)
            est = frozenset(key)
            if est in estimates:
                raise field_error(ModelError, "accel_bounds", "duplicate estimate", sorted(est))
            estimates.append(est)
            rows.append(check_accel_bounds(value, f"accel_bounds[{','.join(sorted(est))}]"))
        self._game = game
        self._dt = dt
        self._estimates = tuple(estimates)
        self._index = {e: i for i, e in enumerate(estimates)}
        self._accel = np.array(rows, dtype=np.float64).reshape(-1, 2)
        self.packed = game.kernel_params()
        self.kernel_tol = kernel_tolerances(game.agent1, game.agent2)
        self._sets: dict[frozenset[str], OrderCaptureSet] = {}

    @property
    def game(self) -> TwoAgentGame:
        return self._game

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def estimates(self) -> tuple[frozenset[str], ...]:
        """The estimates, in the index order used by :meth:`decide_batch`."""
        return self._estimates

    def accel_of(self, estimate: Iterable[str]) -> tuple[float, float]:
        """The vehicle-2 acceleration bounds of ``estimate``."""
        row = self._accel[self.estimate_row(estimate)]
        return (float(row[0]), float(row[1]))

    def estimate_row(self, estimate: Iterable[str]) -> int:
        """The row of ``estimate`` in the supervisor's acceleration table (``EstimatorError`` for
        an estimate it was not built for)."""
        key = estimate if isinstance(estimate, frozenset) else frozenset(estimate)
        try:
            return self._index[key]
        except KeyError:
            raise field_error(
                EstimatorError, "estimate", "is not one of the supervisor's estimates",
                sorted(key),
            ) from None

    def capture_set(self, estimate: Iterable[str]) -> OrderCaptureSet:
        """``Ĉ_q̂ = Pre_L ∩ Pre_H`` for the bounds of ``estimate`` (Prop. 15, Lemma 1)."""
        key = self._estimates[self.estimate_row(estimate)]
        if key not in self._sets:
            self._sets[key] = order_pre(self._game, *self.accel_of(key))
        return self._sets[key]

    def _raise(self, code: int, state: np.ndarray, ud: float, field: str = "state") -> None:
        if code == 1:
            col = 0 if not math.isfinite(state[0]) else 2
            raise field_error(StateError, f"{field}[{col}]", "must be finite", float(state[col]))
        if code == 2:
            raise speed_error(f"{field}[1]", self._game.agent1, float(state[1]))
        if code == 3:
            raise speed_error(f"{field}[3]", self._game.agent2, float(state[3]))
        if code == 4:
            raise field_error(
                StateError, "u_desired",
                f"must be finite and in [u_low, u_high] = [{self._game.u_low}, "
                f"{self._game.u_high}]", float(ud),
            )

    @staticmethod
    def state4(state: Any) -> tuple[float, float, float, float]:
        """``(p1, v1, p2, v2)`` of one state as floats (``StateError`` naming ``state`` otherwise)."""
        try:
            p1, v1, p2, v2 = state
            return float(p1), float(v1), float(p2), float(v2)
        except (TypeError, ValueError):
            raise field_error(
                StateError, "state", "must be 4 numbers (p1, v1, p2, v2)", np.shape(state)
            ) from None

    def decide(self, estimate: Iterable[str], state: Any, u_desired: float) -> SupervisorDecision:
        """The input to hold for the next ``dt`` (scalar fast path).

        ``u_desired`` passes iff it is admissible; otherwise the nearest admissible input, or the
        eq. (4) fallback when none is admissible (module docstring).
        """
        row = self._accel[self.estimate_row(estimate)]
        p1, v1, p2, v2 = self.state4(state)
        ud = float(u_desired)
        u, o, code = _decide_one(
            self.packed, self.kernel_tol, self._dt, row[0], row[1], p1, v1, p2, v2, ud
        )
        if code:
            self._raise(code, np.array([p1, v1, p2, v2]), ud)
        return SupervisorDecision(float(u), bool(o))

    def decide_batch(
        self, estimate_index: Any, states: Any, u_desired: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`decide`: ``(u, overridden)`` arrays of shape ``(N,)``.

        Parameters
        ----------
        estimate_index : int array (N,)
            Index into :attr:`estimates` per state.
        states : float array (N, 4)
        u_desired : float array (N,)
        """
        x = np.ascontiguousarray(states, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 4:
            raise field_error(StateError, "states", "must have shape (N, 4)", x.shape)
        n = x.shape[0]
        idx = np.asarray(estimate_index)
        if idx.shape != (n,) or not np.issubdtype(idx.dtype, np.integer):
            raise field_error(
                StateError, "estimate_index", f"must be an integer array of shape ({n},)",
                (idx.shape, str(idx.dtype)),
            )
        ud = np.ascontiguousarray(u_desired, dtype=np.float64)
        if ud.shape != (n,):
            raise field_error(StateError, "u_desired", f"must have shape ({n},)", ud.shape)
        out_u = np.empty(n)
        out_o = np.empty(n, dtype=np.bool_)
        i, code = _decide_batch(
            self.packed, self.kernel_tol, self._dt, self._accel, idx.astype(np.int64), x, ud, out_u, out_o
        )
        if code == 5:
            raise field_error(
                StateError, f"estimate_index[{i}]",
                f"must be in [0, {len(self._estimates) - 1}]", int(idx[i]),
            )
        if code:
            self._raise(code, x[i], float(ud[i]), field=f"states[{i}]")
        return out_u, out_o

    def admissible(self, estimate: Iterable[str], state: Any) -> list[tuple[float, float]]:
        """The admissible inputs of this step as disjoint closed intervals, ascending.

        ``[u_low, u*] ∪ [u**, u_high]`` (merged when they overlap; empty list when no input is
        admissible, i.e. the state is in ``Ĉ_q̂``).
        """
        row = self._accel[self.estimate_row(estimate)]
        p1, v1, p2, v2 = self.state4(state)
        ha, us, hb, uss, code = _admissible_one(
            self.packed, self.kernel_tol, self._dt, row[0], row[1], p1, v1, p2, v2
        )
        if code:
            self._raise(code, np.array([p1, v1, p2, v2]), 0.0)
        ul, uh = self._game.u_low, self._game.u_high
        parts: list[tuple[float, float]] = []
        if ha:
            parts.append((ul, float(us)))
        if hb:
            if parts and float(uss) <= parts[0][1]:
                parts[0] = (ul, uh)
            else:
                parts.append((float(uss), uh))
        return parts

