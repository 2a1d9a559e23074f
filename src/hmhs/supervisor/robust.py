"""The supervisor under measurement errors and delays: decide for every consistent state.

With errors and delays (``hmhs.measurement``) the supervisor does not know the state, only a set
that contains it. Here that set is a box ``[lo, hi]`` per vehicle (the consistent-state filter
of :class:`SceneMeasuredController`), and an input passes only if it is admissible from EVERY state
of the box: one of the two plans of ``hmhs.supervisor.order`` ("``u`` for ``dt``, then ``u_L``
for ever" = AFTER, "..., then ``u_H``" = BEFORE) must be collision-free from all of them.

Corners suffice (proof)
-----------------------
Write the box as ``B = B_1 × B_2`` (vehicle 1's ``(p1, v1)`` times vehicle 2's ``(p2, v2)``).
Plan AFTER is collision-free from ``x`` iff ``e1(x1) > tB(x2)`` (plus the guard band), with
``e1`` vehicle 1's entry time into ``[L1, U1]`` under the plan and ``tB`` vehicle 2's latest exit
from ``[L2, U2]`` (``hmhs.supervisor.order``); plan BEFORE iff ``f1(x1) < tA(x2)`` (exit before
the earliest arrival).

1. Both vehicles' flows are order preserving in the initial state for a fixed input signal
   (cooperative ``ṗ = v``, scalar ``v̇``; comparison theorem, ``hmhs.measurement``): a state
   that is higher in both ``p`` and ``v`` is ahead at every later time, so every first-passage
   time is nonincreasing in ``(p, v)``. Hence ``e1, f1`` are nonincreasing in ``x1`` (the plan is
   a fixed piecewise-constant signal) and ``tA, tB`` are nonincreasing in ``x2`` (the constant
   extremes ``a_high`` / ``a_low`` of the estimate).
2. The constraint of a plan is a comparison of a function of ``x1`` with a function of ``x2``,
   and ``B`` is a product, so it holds on all of ``B`` iff it holds at its worst pair:
   AFTER iff ``e1(hi_1) > tB(lo_2)`` (vehicle 1 highest and fastest, vehicle 2 lowest and
   slowest); BEFORE iff ``f1(lo_1) < tA(hi_2)``. Both corners belong to ``B``, so the test is
   exact, not only sufficient, for each plan.
3. "Vehicle 2 is past its zone" holds on all of ``B`` iff ``p2(lo) > U2``; likewise vehicle 1.
   Vehicle 2 may already be in its zone somewhere in ``B`` iff ``p2(hi) >= L2``; then
   ``tA = 0`` (the first-passage time of a distance <= 0).

So the robust admissible set is ``[u_L, u*(hi_1, lo_2)] ∪ [u**(lo_1, hi_2), u_H]``, computed by the
same kernel as the exact one (``decide_windows_kernel``) with a different vehicle-1 state per plan and
vehicle 2's window ``[tA(hi_2), tB(lo_2)]``. With ``lo = hi`` this is the exact supervisor's
computation, call for call: identical decisions for a zero error model.

One plan for the whole box is required (not "for each state some plan"): recursive feasibility
needs the continuation of the chosen plan to be feasible from every state the next box can
contain. The guarantee (:class:`SceneMeasuredController`): if (a) every reading error is within the
bounds, (b) the estimate is correct and every agent's acceleration is in the bounds used (its
estimate's, or the envelope after a monitor flag, and the agent is then truly inside the
envelope), (c) at the first step some input is admissible for the first box, then every later
box admits an input (the tail of the previous plan: the next box lies inside the image of the
previous one under the applied input, because the filter intersects the fresh measurement box
with that image; the estimate's bounds only shrink, Def. 10 (ii)) and no collision happens.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs._jit import njit
from hmhs.errors import ModelError, StateError, field_error
from hmhs.kinematics import time_past, time_to
from hmhs.measurement import (
    advance_boxes,
    consistent_box_kernel,
    measurement_box,
    reading_in_range,
)
from hmhs.supervisor.order import OrderSupervisor, decide_windows_kernel, threshold_kernel
from hmhs.supervisor.plans import decide_kernel

__all__ = ["RobustOrderSupervisor", "SceneMeasuredController", "scene_box_windows",
           "scene_box_windows_batch", "scene_decide_box", "scene_decide_box_batch"]


@njit(cache=True)
def _box_windows(g, a_low, a_high, p2lo, v2lo, p2hi, v2hi):
    """Vehicle 2's window over the box: ``tA`` from its upper corner, ``tB`` from its lower one."""
    k1, k2, k3, vmin, vmax = g[7], g[8], g[9], g[10], g[11]
    # the same closed forms as ``kinematics.band_window``, each from its own corner
    t_a = time_to(k1 * a_high - k3, k2, v2hi, vmin, vmax, g[12] - p2hi)
    t_b = time_past(k1 * a_low - k3, k2, v2lo, vmin, vmax, g[13] - p2lo)
    return t_a, t_b


@njit(cache=True)
def _lo_past(g, p1lo, p2lo):
    """Some vehicle is past its conflict interval from every state of the box."""
    return p1lo > g[6] or p2lo > g[13]


@njit(cache=True)
def _robust_batch(g, tol, dt, accel, idx, lo, hi, ud, out_u, out_o, out_f):
    for i in range(lo.shape[0]):
        j = idx[i]
        if j < 0 or j >= accel.shape[0]:
            return i, 5
        u = ud[i]
        if not (u >= g[14] and u <= g[15]):
            return i, 4
        if _lo_past(g, lo[i, 0], lo[i, 2]):
            out_u[i] = u  # past its conflict interval from every state of the box
            out_o[i] = False
            out_f[i] = True
            continue
        t_a, t_b = _box_windows(g, accel[j, 0], accel[j, 1], lo[i, 2], lo[i, 3], hi[i, 2], hi[i, 3])
        uu, o, f = decide_windows_kernel(g, tol, dt, hi[i, 0], hi[i, 1], lo[i, 0], lo[i, 1], t_a, t_b, u)
        out_u[i] = uu
        out_o[i] = o
        out_f[i] = f
    return -1, 0


@njit(cache=True)
def _robust_one(g, tol, dt, a_low, a_high, p1lo, v1lo, p2lo, v2lo, p1hi, v1hi, p2hi, v2hi, ud):
    """Scalar :func:`_robust_batch` (the box given by its corners): ``(u, overridden, code)``,
    code 4 for ``ud`` outside ``[u_L, u_H]``, 6 for a box with ``lo > hi`` or non-finite corners."""
    if not (ud >= g[14] and ud <= g[15]):
        return ud, False, 4
    if not (p1lo <= p1hi and v1lo <= v1hi and p2lo <= p2hi and v2lo <= v2hi):
        return ud, False, 6
    if not (math.isfinite(p1lo) and math.isfinite(p1hi)
            and math.isfinite(p2lo) and math.isfinite(p2hi)):
        return ud, False, 6
    if _lo_past(g, p1lo, p2lo):
        return ud, False, 0
    t_a, t_b = _box_windows(g, a_low, a_high, p2lo, v2lo, p2hi, v2hi)
    u, o, _ = decide_windows_kernel(g, tol, dt, p1hi, v1hi, p1lo, v1lo, t_a, t_b, ud)
    return u, o, 0


@njit(cache=True)
def _robust_sets(g, tol, dt, accel, idx, lo, hi, out):
    """``(has_after, u*, has_before, u**)`` per box (rows of ``out``)."""
    for i in range(lo.shape[0]):
        j = idx[i]
        if _lo_past(g, lo[i, 0], lo[i, 2]):
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = 1.0, g[15], 1.0, g[14]
            continue
        t_a, t_b = _box_windows(g, accel[j, 0], accel[j, 1], lo[i, 2], lo[i, 3], hi[i, 2], hi[i, 3])
        ha, us, hb, uss = threshold_kernel(
            g, tol[0], tol[1], hi[i, 0], hi[i, 1], lo[i, 0], lo[i, 1], dt, t_a, t_b
        )
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = 1.0 if ha else 0.0, us, 1.0 if hb else 0.0, uss
    return -1, 0


class RobustOrderSupervisor:
    """Corner-robust decisions of a two-agent :class:`OrderSupervisor` (module docstring).

    Parameters
    ----------
    base : OrderSupervisor
        Game, estimates and their acceleration bounds, ``dt``.
    envelope : (low, high), optional
        Acceleration envelope of an agent outside the model; it gets the index
        :attr:`envelope_index` after the base estimates.
    """

    def __init__(self, base: OrderSupervisor, envelope: tuple[float, float] | None = None) -> None:
        if not isinstance(base, OrderSupervisor):
            raise field_error(ModelError, "base", "must be an OrderSupervisor", type(base).__name__)
        self.base = base
        rows = [base.accel_of(e) for e in base.estimates]
        self.envelope_index = -1
        if envelope is not None:
            lo, hi = float(envelope[0]), float(envelope[1])
            if not lo < hi:
                raise field_error(ModelError, "envelope", "must satisfy low < high", envelope)
            self.envelope_index = len(rows)
            rows.append((lo, hi))
        self._accel = np.array(rows, dtype=np.float64)
        self._rows = [(float(a), float(b)) for a, b in rows]
        self.packed = base.packed
        self.kernel_tol = base.kernel_tol
        self.dt = base.dt

    @property
    def estimates(self) -> tuple[frozenset[str], ...]:
        return self.base.estimates

    @property
    def accel(self) -> np.ndarray:
        """``(rows, 2)`` acceleration bounds: the base estimates, then the envelope (if any)."""
        return self._accel

    def _check(self, idx: Any, lo: Any, hi: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        if lo.ndim != 2 or lo.shape[1] != 4 or hi.shape != lo.shape:
            raise field_error(StateError, "box", "lo and hi must have one shape (N, 4)", (lo.shape, hi.shape))
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise field_error(StateError, "box", "must be finite")
        if np.any(lo > hi):
            raise field_error(StateError, "box", "must satisfy lo <= hi")
        idx = np.asarray(idx)
        if idx.shape != (lo.shape[0],) or not np.issubdtype(idx.dtype, np.integer):
            raise field_error(StateError, "estimate_index",
                              f"must be an integer array of shape ({lo.shape[0]},)", idx.shape)
        return idx.astype(np.int64), lo, hi

    def decide(self, estimate: Any, lo: Any, hi: Any, u_desired: float) -> Any:
        """Scalar fast path of :meth:`decide_box` for one box (``estimate``: a set of modes or
        ``"envelope"``); returns a ``SupervisorDecision``."""
        from hmhs.supervisor.order import SupervisorDecision

        j = self.envelope_index if estimate == "envelope" else self.base.estimate_row(estimate)
        if j < 0:
            raise field_error(StateError, "estimate", "no envelope is configured", estimate)
        p1l, v1l, p2l, v2l = self.base.state4(lo)
        p1h, v1h, p2h, v2h = self.base.state4(hi)
        a_low, a_high = self._rows[j]
        u, o, code = _robust_one(self.packed, self.kernel_tol, self.dt, a_low, a_high, p1l, v1l, p2l, v2l,
                                 p1h, v1h, p2h, v2h, float(u_desired))
        if code == 4:
            raise field_error(StateError, "u_desired", "must be finite and in [u_low, u_high]",
                              u_desired)
        if code == 6:
            raise field_error(StateError, "box", "must be finite and satisfy lo <= hi")
        return SupervisorDecision(u, o)

    def prefix_ok(self, estimate_index: Any, lo: Any, hi: Any, u: Any, steps: int) -> np.ndarray:
        """Whether "``u`` held for ``steps`` periods, then ``u_L`` (or ``u_H``) for ever" is
        collision-free from every state of each box (the actuator's queue at the start of a run:
        those inputs are committed before the first decision takes effect)."""
        idx, lo, hi = self._check(estimate_index, lo, hi)
        ud = np.ascontiguousarray(u, dtype=np.float64)
        out_u, out_o, out_f = np.empty(lo.shape[0]), np.empty(lo.shape[0], dtype=np.bool_), \
            np.empty(lo.shape[0], dtype=np.bool_)
        _robust_batch(self.packed, self.kernel_tol, steps * self.dt, self._accel, idx, lo, hi, ud, out_u,
                      out_o, out_f)
        return ~out_o

    def decide_box(
        self, estimate_index: Any, lo: Any, hi: Any, u_desired: Any, feasible: bool = False
    ) -> tuple[np.ndarray, ...]:
        """``(u, overridden)`` per box: ``u_desired`` if admissible from every state of the box.

        Speeds of ``lo``/``hi`` must already lie in ``[vmin, vmax]`` (``measurement_box`` clips).
        With ``feasible=True`` also the array telling where some input was admissible (False:
        the eq. (4) fallback decided).
        """
        idx, lo, hi = self._check(estimate_index, lo, hi)
        ud = np.ascontiguousarray(u_desired, dtype=np.float64)
        if ud.shape != (lo.shape[0],):
            raise field_error(StateError, "u_desired", f"must have shape ({lo.shape[0]},)", ud.shape)
        out_u = np.empty(lo.shape[0])
        out_o = np.empty(lo.shape[0], dtype=np.bool_)
        out_f = np.empty(lo.shape[0], dtype=np.bool_)
        i, code = _robust_batch(self.packed, self.kernel_tol, self.dt, self._accel, idx, lo, hi, ud, out_u,
                                out_o, out_f)
        if code == 5:
            raise field_error(StateError, f"estimate_index[{i}]", f"must be in [0, {len(self._accel) - 1}]",
                              int(idx[i]))
        if code == 4:
            raise field_error(StateError, f"u_desired[{i}]", "must be finite and in [u_low, u_high]",
                              float(ud[i]))
        return (out_u, out_o, out_f) if feasible else (out_u, out_o)

    def admissible_box(self, estimate_index: Any, lo: Any, hi: Any) -> np.ndarray:
        """``(N, 4)``: ``has_after, u*, has_before, u**`` of the robust admissible set per box."""
        idx, lo, hi = self._check(estimate_index, lo, hi)
        out = np.empty((lo.shape[0], 4))
        _robust_sets(self.packed, self.kernel_tol, self.dt, self._accel, idx, lo, hi, out)
        return out

    def has_admissible(self, estimate_index: Any, lo: Any, hi: Any) -> np.ndarray:
        """Whether some input is admissible from every state of each box (robust ``x ∉ Ĉ``)."""
        s = self.admissible_box(estimate_index, lo, hi)
        return (s[:, 0] > 0) | (s[:, 2] > 0)


# ----------------------------------------------------------------------------------------------
# N agents (hmhs.scene): the same corner argument, one window per zone
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def box_zone_windows(agents, zone_agent, zones, bounds, lo, hi, t_in, t_out):
    """Per zone, the agent's window over its box: entry ``t_in`` from the upper corner under the
    top of its bounds, exit ``t_out`` from the lower corner under the bottom
    (``kinematics.band_window`` with a corner per time; identical to it for a point box)."""
    for z in range(zones.shape[0]):
        i = zone_agent[z]
        k1, k2, k3, vmin, vmax = agents[i, 0], agents[i, 1], agents[i, 2], agents[i, 3], agents[i, 4]
        plo, vlo, phi, vhi = lo[2 + 2 * i], lo[3 + 2 * i], hi[2 + 2 * i], hi[3 + 2 * i]
        if plo > zones[z, 3]:
            t_in[z], t_out[z] = math.inf, -math.inf  # past the zone from every state of the box
            continue
        t_in[z] = time_to(k1 * bounds[i, 1] - k3, k2, vhi, vmin, vmax, zones[z, 2] - phi)
        t_out[z] = time_past(k1 * bounds[i, 0] - k3, k2, vlo, vmin, vmax, zones[z, 3] - plo)


def scene_box_windows(
    supervisor: Any, estimate: Any, lo: Any, hi: Any, bounds: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-zone agent windows ``(t_in, t_out)`` valid for every state of the box ``[lo, hi]``.

    Parameters
    ----------
    supervisor : hmhs.supervisor.plans.PlanSupervisor
        The scene's supervisor (``scene.supervisor()``).
    estimate : joint estimate (one set of modes per agent)
    lo, hi : (2N+2,) arrays
        Corners of the consistent box (speeds in range, ``lo <= hi``).
    bounds : (N, 2) array, optional
        Acceleration bounds per agent instead of those of the estimate (e.g. an envelope for a
        flagged agent).
    """
    lo = np.ascontiguousarray(lo, dtype=np.float64).reshape(-1)
    hi = np.ascontiguousarray(hi, dtype=np.float64).reshape(-1)
    if lo.shape != (supervisor.state_dim,) or hi.shape != lo.shape or np.any(lo > hi):
        raise field_error(StateError, "box", f"lo, hi must be {supervisor.state_dim} numbers, lo <= hi",
                          (lo.shape, hi.shape))
    if bounds is None:
        bounds = supervisor.accel_rows(supervisor.estimate_index(estimate))
    bounds = np.ascontiguousarray(bounds, dtype=np.float64).reshape(-1, 2)
    nz = len(supervisor.zones)
    t_in, t_out = np.empty(nz), np.empty(nz)
    k = supervisor.kernel_arrays()
    box_zone_windows(k["agents"], k["zone_agent"], k["zones"], bounds, lo, hi, t_in, t_out)
    return t_in, t_out


@njit(cache=True)
def _box_decide_one(e, tol, agents, zone_agent, zones, acc, est, lo, hi, ud, dt, kind, S, res):
    """Scalar robust decision in one kernel: box windows (bounds ``acc[i, est[i]]``), then the
    plan decision with the ego's lower corner for BEFORE and its upper corner for AFTER."""
    for j in range(lo.shape[0]):
        if not (lo[j] <= hi[j] and math.isfinite(lo[j]) and math.isfinite(hi[j])):
            return math.nan, False, 6
    if not (e[3] <= lo[1] and hi[1] <= e[4]):  # ego speeds in [vmin, vmax] (e: params, u_L, u_H)
        return math.nan, False, 6
    bounds = np.empty((agents.shape[0], 2))
    for i in range(agents.shape[0]):
        bounds[i, 0], bounds[i, 1] = acc[i, est[i], 0], acc[i, est[i], 1]
    nz = zones.shape[0]
    t_in, t_out = np.empty(nz), np.empty(nz)
    act = np.empty(nz, dtype=np.bool_)
    s_lo, s_hi, fl = np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64)
    box_zone_windows(agents, zone_agent, zones, bounds, lo, hi, t_in, t_out)
    u, o = decide_kernel(e, tol, zones, t_in, t_out, lo[0], lo[1], hi[0], hi[1], ud, dt, kind, S,
                         res, act, s_lo, s_hi, fl)
    return u, o, 0


def scene_decide_box(supervisor: Any, estimate: Any, lo: Any, hi: Any, u_desired: float,
                     bounds: Any = None, *, margin: bool = True) -> Any:
    """Robust decision of the N-agent supervisor for the box ``[lo, hi]`` (a ``PlanDecision``).

    Every constraint of a plan is "ego entry after the agent's latest exit" (AFTER) or "ego exit
    before the agent's earliest entry" (BEFORE) for one zone; the ego's times are nonincreasing
    in the ego state, the agent's in the agent state (order preservation, module docstring), so
    the plan is feasible from the whole box iff every AFTER constraint holds with the ego's upper
    corner and the agent's lower one, and every BEFORE constraint with the ego's lower corner and
    the agent's upper one. ``PlanSupervisor.decide_windows`` takes exactly these: the windows of
    :func:`scene_box_windows` and the two ego corners. For a point box it is
    ``PlanSupervisor.decide_full`` (``margin=False``: ``decide`` plus a NaN margin).
    """
    lo = np.asarray(lo, dtype=float).reshape(-1)
    hi = np.asarray(hi, dtype=float).reshape(-1)
    if margin:
        t_in, t_out = scene_box_windows(supervisor, estimate, lo, hi, bounds)
        return supervisor.decide_windows(t_in, t_out, (lo[0], lo[1]), (hi[0], hi[1]), u_desired)
    from hmhs.supervisor.plans import PlanDecision

    # one kernel (the decision of decide_windows without its margin search and argument checks)
    dim = supervisor.state_dim

    def bad_box() -> StateError:
        return field_error(StateError, "box", f"lo, hi must be {dim} finite numbers, lo <= hi, "
                           "ego speeds in [vmin, vmax]", (lo.shape, hi.shape))

    if lo.shape != (dim,) or hi.shape != lo.shape:
        raise bad_box()
    ud = float(u_desired)
    ul, uh = supervisor.u_bounds
    if not ul <= ud <= uh:
        raise field_error(StateError, "u_desired", f"must be finite and in [{ul}, {uh}]", ud)
    k = supervisor.kernel_arrays()
    acc = k["acc"]
    if bounds is None:
        est = supervisor.estimate_index(estimate)
    else:  # caller's bounds (an envelope): one table row per agent
        acc = np.ascontiguousarray(bounds, dtype=float).reshape(-1, 1, 2)
        est = np.zeros(acc.shape[0], dtype=np.int64)
    u, o, code = _box_decide_one(k["e"], k["tol"], k["agents"], k["zone_agent"], k["zones"], acc, est,
                                 lo, hi, ud, supervisor.dt, k["kind"], k["horizon_steps"],
                                 k["resolution"])
    if code:
        raise bad_box()
    return PlanDecision(float(u), bool(o), math.nan)


@njit(cache=True)
def _box_zone_windows_batch(agents, zone_agent, zones, bounds, lo, hi, t_in, t_out):
    """:func:`box_zone_windows` for ``n`` boxes (``bounds`` ``(n, N, 2)``)."""
    for r in range(lo.shape[0]):
        box_zone_windows(agents, zone_agent, zones, bounds[r], lo[r], hi[r], t_in[r], t_out[r])


def scene_box_windows_batch(supervisor: Any, bounds: Any, lo: Any, hi: Any
                            ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scene_box_windows` for ``n`` boxes: ``bounds`` ``(n, N, 2)`` (the acceleration
    bounds used per box and agent: ``supervisor.accel_rows(estimates)`` or an envelope), ``lo``,
    ``hi`` ``(n, 2N+2)``; returns ``(t_in, t_out)`` of shape ``(n, Z)``."""
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    b = np.ascontiguousarray(bounds, dtype=np.float64)
    n, dim, na = lo.shape[0], supervisor.state_dim, len(supervisor.agents)
    if lo.shape != (n, dim) or hi.shape != lo.shape or b.shape != (n, na, 2):
        raise field_error(StateError, "box", f"lo, hi must have shape (n, {dim}) and bounds (n, {na}, 2)",
                          (lo.shape, hi.shape, b.shape))
    k = supervisor.kernel_arrays()
    t_in, t_out = np.empty((n, len(supervisor.zones))), np.empty((n, len(supervisor.zones)))
    _box_zone_windows_batch(k["agents"], k["zone_agent"], k["zones"], b, lo, hi, t_in, t_out)
    return t_in, t_out


def scene_decide_box_batch(supervisor: Any, bounds: Any, lo: Any, hi: Any, u_desired: Any, *,
                           margin: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vectorised :func:`scene_decide_box`: ``(u, overridden, margin or None)`` per box.

    The same corner argument (:func:`scene_decide_box`): per zone the agent's window over its
    box (:func:`scene_box_windows_batch`), the ego's lower corner for the BEFORE constraints and
    its upper corner for the AFTER constraints (``PlanSupervisor.decide_windows_batch``). A
    negative margin means no plan is feasible from the whole box (the eq. (4)-style fallback
    decided).
    """
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    t_in, t_out = scene_box_windows_batch(supervisor, bounds, lo, hi)
    return supervisor.decide_windows_batch(t_in, t_out, lo[:, :2], hi[:, :2], u_desired,
                                           margin=margin)


class SceneMeasuredController:
    """Sensing filter, model monitors and actuation queue around an N-agent supervisor.

    The N-agent form of the two-vehicle filter (module docstring): per step ``k``

    1. :meth:`observe` takes a reading ``y`` of the joint state ``(p0, v0, ..., pN, vN)`` that
       refers to step ``j <= k`` (measurement delay ``m = k − j``; while ``k < m`` the first
       reading is repeated and is not *fresh*). The measurement box ``y ± ē`` (speeds clipped,
       ``hmhs.measurement.measurement_box``) is propagated from ``j`` to ``k`` (the ego under the
       inputs it was given, each agent under the acceleration bounds held at each of those
       steps) and intersected with the previous box propagated one step; an empty intersection
       for a vehicle (farther apart than rounding: no admissible motion links the boxes) marks
       it *inconsistent* and restarts its box from the measurement; boxes that miss each other
       by rounding only keep their touching point (inside the propagated box, as recursive
       feasibility needs);
    2. one :class:`hmhs.monitor.ModelMonitor` per agent checks the agent's fresh speed readings
       (allowing for ``ē_v``); an agent that fails it, or is inconsistent, is *flagged* (sticky).
       A flagged agent with a configured envelope is bounded by the envelope from then on (its
       box restarts from the measurement); without an envelope the flag is only recorded;
    3. :meth:`decide_batch`: the box is propagated over the actuation delay ``a`` (the queued
       inputs are known, every agent under its current bounds) and the input passes only if some
       plan is feasible from every state of that box (:func:`scene_decide_box_batch`); the input
       applied now is the one decided ``a`` steps ago (at the start: the desired input of step 0).

    A run is *initially feasible* when the first decision box admits an input and, with
    ``a > 0``, the queued start ("desired input of step 0 for ``a dt``, then a plan of the family
    at steps of ``a dt``") is feasible from every state of the first box. The guarantee (module
    docstring: corners, recursive feasibility through the intersection of step 1) holds for
    initially feasible runs whose errors are within the bounds and whose agents stay inside their
    modes, or inside their envelope after a flag.

    ``robust=False`` is the negative control: the plain supervisor decides from the reading (speeds
    clipped) as if it were the state, the delays are ignored and nothing is flagged.

    Parameters
    ----------
    supervisor : hmhs.supervisor.plans.PlanSupervisor
    model : hmhs.measurement.MeasurementModel
        Bounds for the ``N + 1`` vehicles (ego first) and the two delays.
    bands : sequence (one per agent) of sequences of (low, high)
        Every mode's acceleration band ``[β − d̄, β + d̄]`` (the monitors' model).
    envelopes : sequence (one per agent) of (low, high) or None
        Fallback bounds after a flag (None: record only).
    window_steps : int
        Window of the monitors' window test (the detection window, in steps).
    robust : bool
    """

    def __init__(self, supervisor: Any, model: Any, bands: Any, envelopes: Any = None,
                 window_steps: int = 1, robust: bool = True) -> None:
        na = len(supervisor.agents)
        self.sup = supervisor
        self.model = model
        self.dynamics = (supervisor.ego, *supervisor.agents)
        self.dt = float(supervisor.dt)
        self.e_p, self.e_v = model.errors(na + 1)
        self.m, self.a = model.delay_steps(self.dt)
        self.n_agents = na
        self.bands = [list(b) for b in bands]
        envs = [None] * na if envelopes is None else list(envelopes)
        if len(self.bands) != na or len(envs) != na:
            raise field_error(ModelError, "bands", f"and envelopes must hold one entry per agent ({na})")
        self.envelopes = envs
        self.has_envelope = np.array([e is not None for e in envs], dtype=bool)
        self.envelope_rows = np.array([e if e is not None else (0.0, 0.0) for e in envs], dtype=float)
        self.window_steps = int(window_steps)
        # the filter kernel's packed arrays: dynamics (k1, k2, k3, vmin, vmax) per vehicle, the
        # speed slack of the range check (measurement_box)
        self._prm = np.array([dyn.params for dyn in self.dynamics], dtype=np.float64)
        self._err = np.empty(2 * (na + 1))  # the error of every state entry, from e_p, e_v
        self._slack = np.array([tolerances.POSITION_ATOL + tolerances.REL_TOL * abs(dyn.vmax)
                                for dyn in self.dynamics])
        self.use_robust = bool(robust)
        self.margins = False  # True: the margin of every decision (online controller)
        # N = 1 and Prop. 15 exactly: the two-agent corner kernels (the same decisions, faster)
        p15 = getattr(supervisor, "prop15", None)
        self._order = None if p15 is None else RobustOrderSupervisor(p15, envelope=envs[0])
        self._prefix = None
        self.reset(1)

    @property
    def estimates(self) -> Any:
        return self.sup.estimates

    def reset(self, batch: int) -> None:
        """Start ``batch`` runs."""
        from hmhs.monitor import ModelMonitor

        self.batch = n = int(batch)
        self.monitors = []
        if self.use_robust:
            for i, dyn in enumerate(self.sup.agents):
                mon = ModelMonitor(dyn, self.bands[i], self.dt, speed_error=float(self.e_v[i + 1]),
                                   window=self.window_steps)
                mon.reset(n)
                self.monitors.append(mon)
        self.k = 0
        self._last_index = -1
        self.fresh = False
        self.lo = self.hi = None
        self.reading: np.ndarray | None = None
        self._inputs: list[np.ndarray] = []  # applied ego input of each past step (last m + 1)
        self._bounds: list[np.ndarray] = []  # (n, N, 2) agent bounds held at each past step
        self._queue: list[np.ndarray] | None = None
        self.inconsistent = np.zeros((n, self.n_agents), dtype=bool)
        self.ego_inconsistent = np.zeros(n, dtype=bool)
        self.infeasible = np.zeros(n, dtype=bool)
        self.initial_infeasible = np.zeros(n, dtype=bool)
        self.last_margin = np.full(n, np.nan)

    # --- filter -------------------------------------------------------------------------------

    def flagged(self) -> np.ndarray:
        """``(batch, N)``: agents found outside the model (monitor or inconsistent box)."""
        if not self.monitors:
            return np.zeros((self.batch, self.n_agents), dtype=bool)
        mon = np.stack([m.violated for m in self.monitors], axis=1)
        return mon | self.inconsistent

    def _fallback(self, flagged: np.ndarray) -> np.ndarray:
        return flagged & self.has_envelope[None, :]

    def observe(self, reading: Any, time_index: int | None = None, *, field: str = "reading"
                ) -> np.ndarray:
        """Take the reading of this step (of step ``time_index``, default ``k − m``), update the
        consistent box; returns the reading as an array. A reading that is not finite or has a
        speed farther than its error from ``[vmin, vmax]`` raises ``StateError`` naming ``field``
        (``hmhs.measurement.measurement_box``)."""
        y = np.ascontiguousarray(reading, dtype=np.float64)
        j = max(self.k - self.m, 0) if time_index is None else int(time_index)
        self.fresh = self.k == 0 or j > self._last_index
        self._last_index = j
        self.reading = y
        if not self.use_robust:
            return y
        n, d = self.batch, 2 * (self.n_agents + 1)
        self._err[0::2], self._err[1::2] = self.e_p, self.e_v  # e_p may change between steps
        if y.shape != (n, d):
            raise field_error(StateError, field, f"must have shape ({n}, {d})", y.shape)
        if not reading_in_range(self._prm, y, self._err, self._slack):
            measurement_box(y, self.e_p, self.e_v, self.dynamics, field=field)  # raises, naming it
            raise field_error(StateError, field, "must be finite")
        was = self.flagged()
        if self.fresh:
            for i, mon in enumerate(self.monitors):
                mon.update(y[:, 3 + 2 * i], time=j * self.dt)
            fb = self._fallback(self.flagged())
        else:  # the monitors saw nothing new
            fb = self._fallback(was)
        lag = self.k - j
        has_prev = self.lo is not None
        if lag or has_prev:
            inputs = np.stack(self._inputs)
            bounds = np.stack(self._bounds)
        else:
            inputs, bounds = np.empty((0, n)), np.empty((0, n, self.n_agents, 2))
        lo, hi = np.empty((n, d)), np.empty((n, d))
        ok = consistent_box_kernel(
            self._prm, y, self._err, self._slack, inputs, bounds, lag, fb,
            self.envelope_rows, has_prev, self.lo if has_prev else lo, self.hi if has_prev else hi,
            fb & ~self._fallback(was), self.dt, lo, hi, self.ego_inconsistent, self.inconsistent)
        if not ok:  # unreachable: reading_in_range passed
            raise field_error(StateError, field, "must be finite, speeds within their errors of "
                              "[vmin, vmax]")
        self.lo, self.hi = lo, hi
        return y

    def clipped(self, reading: np.ndarray) -> np.ndarray:
        """The reading with every speed clipped onto ``[vmin, vmax]`` (the negative control)."""
        y = np.array(reading, dtype=float)
        for i, dyn in enumerate(self.dynamics):
            y[:, 2 * i + 1] = np.clip(y[:, 2 * i + 1], dyn.vmin, dyn.vmax)
        return y

    def rule_input(self, agent: int) -> np.ndarray:
        """The speed reading the agent's detection rule sees (clipped for the negative control)."""
        y = self.reading if self.use_robust else self.clipped(self.reading)
        return y[:, 3 + 2 * agent]

    # --- decision -----------------------------------------------------------------------------

    def _prefix_supervisor(self) -> Any:
        """The supervisor at step ``a dt`` (plans "u for a dt, then the family at steps a dt")."""
        if self._prefix is None:
            from hmhs.supervisor.plans import PlanSupervisor

            s = self.sup
            bounds = []
            for i, keys in enumerate(s.estimates):
                idx = np.zeros((len(keys), self.n_agents), dtype=np.int64)
                idx[:, i] = np.arange(len(keys))
                rows = s.accel_rows(idx)[:, i]
                bounds.append({q: (float(r[0]), float(r[1])) for q, r in zip(keys, rows, strict=True)})
            self._prefix = PlanSupervisor(s.ego, s.u_bounds, s.agents, s.zones, bounds,
                                          self.a * self.dt, family=s.family, horizon=s.horizon)
        return self._prefix

    def decide_boxes(self, bounds: np.ndarray, lo: np.ndarray, hi: np.ndarray, ud: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The robust decision of :meth:`decide_batch` for the decision boxes ``[lo, hi]`` (the
        consistent boxes propagated over the actuation delay) and the agents' acceleration
        bounds ``(n, N, 2)`` (envelopes of flagged agents included): ``(u, overridden,
        feasible, margin)`` per box (:func:`scene_decide_box_batch`; margin NaN where not
        computed). A subclass may decide differently from the same boxes; the filter, queue
        and bookkeeping stay here (the SUMO controller, ``hmhs.integrations.sumo.measured``,
        runs the same compiled filter step inside its own one-call step)."""
        u, ov, mg = scene_decide_box_batch(self.sup, bounds, lo, hi, ud, margin=self.margins)
        if mg is not None:
            return u, ov, mg >= 0, mg
        # an input that passes has a feasible plan; only overridden boxes may have none
        # (the eq. (4) fallback): the margin search runs for those alone
        mg = np.full(self.batch, np.nan)
        r = np.flatnonzero(ov)
        if r.size:
            _, _, mg[r] = scene_decide_box_batch(self.sup, bounds[r], lo[r], hi[r], ud[r], margin=True)
        return u, ov, ~(mg < 0), mg

    def decide_batch(self, estimate_index: Any, states: Any, u_desired: Any
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The input to apply now, and whether the decision of this step overrode ``u_desired``
        (``states`` is not used: the controller decides from its box)."""
        if self.reading is None:
            raise RuntimeError("SceneMeasuredController: observe a reading before each decision")
        idx = np.asarray(estimate_index, dtype=np.int64).reshape(self.batch, self.n_agents)
        ud = np.asarray(u_desired, dtype=float).reshape(-1)
        bounds = self.sup.accel_rows(idx)
        fb = self._fallback(self.flagged())
        if fb.any():
            bounds = bounds.copy()
            bounds[fb] = self.envelope_rows[np.nonzero(fb)[1]]
        if self._queue is None:
            self._queue = [ud.copy() for _ in range(self.a)]
        if self.use_robust and self._order is not None and not self.margins:
            lo, hi = self.lo, self.hi
            if self._queue:
                lo, hi = self._over_queue(lo, hi, bounds)
            j = idx[:, 0].copy()
            j[fb[:, 0]] = self._order.envelope_index
            u, ov, feasible = self._order_decide(j, lo, hi, ud)
            self.last_margin = np.full(self.batch, np.nan)
            self.infeasible |= ~feasible
            if self.k == 0:
                self.initial_infeasible = ~feasible
                if self.a:  # the queued inputs act before the first decision
                    self.initial_infeasible |= ~self._order.prefix_ok(j, self.lo, self.hi, ud, self.a)
        elif self.use_robust:
            lo, hi = self.lo, self.hi
            if self._queue:
                lo, hi = self._over_queue(lo, hi, bounds)
            u, ov, feasible, mg = self.decide_boxes(bounds, lo, hi, ud)
            self.last_margin = mg
            self.infeasible |= ~feasible
            if self.k == 0:
                self.initial_infeasible = ~feasible
                if self.a:
                    # the queued inputs act before the first decision: they must be safe too
                    _, pov, _ = scene_decide_box_batch(self._prefix_supervisor(), bounds, self.lo,
                                                       self.hi, ud)
                    self.initial_infeasible |= pov
        else:
            u, ov = self.sup.decide_batch(idx, self.clipped(self.reading), ud)
            self.last_margin = np.full(self.batch, np.nan)
        self._queue.append(np.asarray(u, dtype=float))
        applied = self._queue.pop(0)
        self._inputs.append(applied)
        self._bounds.append(bounds)  # accel_rows' own array (or its copy): not shared
        if len(self._inputs) > self.m + 1:
            self._inputs.pop(0)
            self._bounds.pop(0)
        self.k += 1
        return applied, np.asarray(ov, dtype=bool)

    def _over_queue(self, lo: np.ndarray, hi: np.ndarray, bounds: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The boxes after the queued inputs (the actuation delay), every agent under ``bounds``."""
        b = np.ascontiguousarray(np.broadcast_to(bounds, (len(self._queue), *bounds.shape)))
        out_lo, out_hi = np.empty_like(lo), np.empty_like(hi)
        advance_boxes(self._prm, lo, hi, np.stack(self._queue), b, self.dt, out_lo, out_hi)
        return out_lo, out_hi

    def _order_decide(self, j: np.ndarray, lo: np.ndarray, hi: np.ndarray, ud: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``RobustOrderSupervisor.decide_box(..., feasible=True)`` without its argument checks
        (the boxes are the filter's own: finite, ``lo <= hi``), the desired input checked."""
        o = self._order
        n = lo.shape[0]
        out_u, out_o, out_f = np.empty(n), np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
        i, code = _robust_batch(o.packed, o.kernel_tol, o.dt, o.accel, j, lo, hi, np.ascontiguousarray(ud),
                                out_u, out_o, out_f)
        if code:
            o.decide_box(j, lo, hi, ud)  # raises, naming the entry
        return out_u, out_o, out_f

    def violations(self) -> list[dict[str, Any]]:
        """Every failed monitor test: ``{"agent", "episode", "time", "test"}``."""
        out = []
        for i, mon in enumerate(self.monitors):
            out += [{"agent": i, **r} for r in mon.records()]
        return out
