"""Sampled-time supervisor for one controlled vehicle and N hidden-mode agents (plan families).

Generalises :mod:`hmhs.supervisor.order` (eq. (3)-(4), Thm. 2, Prop. 15) from one conflict to
``Z >= 1`` conflict zones with ``N >= 1`` uncontrolled agents; the argument is in
``docs/scene.md`` (design note §2-§4).

Windows (Lemma 1 bands)
-----------------------
Zone ``z`` is ``Z0_z × Z_z`` (an interval on the ego path times one on its agent's path). From the
agent's state and the acceleration bounds ``[a_low, a_high]`` of ``Reach(q̂_i)`` the agent can be
inside ``Z_z`` only during ``[t_in, t_out]`` (:func:`hmhs.kinematics.band_window`: entry under the
top, exit under the bottom, saturation included). The window does not depend on the ego input.

Plans and admissibility
-----------------------
A *plan* is an open-loop ego input signal from now on. Plan ``π`` is *feasible* if for every active
zone the ego's occupancy ``[e_in, e_out]`` of ``Z0_z`` under ``π`` (exact closed-form times,
:func:`plan_time`, never sub-sampled) is disjoint from the agent's window, in one of two ways:
AFTER (``e_in > t_out + m·guard``, or the ego never enters) or BEFORE (``t_in > e_out + m·guard``).
A zone is inactive when its agent can no longer enter it (``t_in = inf``: past it, or stopping
before it) or the ego is past it. An input ``u`` is *admissible* iff "``u`` for one step ``dt``,
then a plan of the family ``F``" is feasible (``m = 2``). The capture set of a joint estimate is the
set of states from which no plan of ``F`` is feasible (``m = 1``, one guard band less than the
supervisor, as in :mod:`hmhs.supervisor.order`).

Families (both closed under tails: the tail after one step of a plan of ``F`` is in ``F``):

* ``"constant"``: ``{u_L forever, u_H forever}`` (Prop. 15). For one zone this is exactly
  :class:`~hmhs.supervisor.order.OrderSupervisor` and ``Pre_L ∩ Pre_H`` (by order preservation
  only "u then u_L: AFTER" and "u then u_H: BEFORE" can hold first, so only those are evaluated).
* ``"switch-once"``: ``u_H`` for ``s`` steps then ``u_L`` forever, ``u_L`` for ``s`` steps then
  ``u_H`` forever, ``s = 0..S`` (``S`` = horizon in steps), plus both constants. Within one of the
  two sub-families the plans are ordered by aggressiveness, so every AFTER constraint holds on a
  down-set of ``s`` and every BEFORE constraint on an up-set (order preservation); the feasible
  ``s`` are found by bisection per zone (``O(Z log S)`` closed-form times) and the candidate is
  then re-checked directly on every zone (soundness never rests on the monotonicity of rounded
  numbers).

Guarantee (docs/scene.md): if the per-agent estimates are correct (Def. 10 (i)), every agent's
acceleration stays in the bounds of its estimate's ``Reach`` and estimates only move inside
``Reach`` (Def. 10 (ii)), then from a state outside the capture set an admissible input exists at
every step and no collision with any agent happens, at or between the samples (recursive
feasibility: each agent's window after a step lies inside its old window shifted by ``dt``, and
the tail of the chosen plan is in ``F``).

Decision: ``u_d`` passes iff admissible; otherwise the nearest admissible input, verified
admissible. For one active zone the admissible set is ``[u_L, u*] ∪ [u**, u_H]`` (for each plan,
AFTER holds on a down-set of the first input and BEFORE on an up-set, and ``u_L``/``u_H`` start
every plan's tail), so bisection from each bound gives ``u*`` and ``u**`` (ties braking). For
several active zones the admissible set is a union of intervals with gaps; a scan outward from
``u_d`` on both sides at once (step ``(u_H - u_L)/_SCAN``) brackets the first admissible point
and bisection refines it: any admissible input nearer by more than one step lies in an island
narrower than one step (tests/test_plans_nearest.py). The scan runs only when a bound is
admissible, as along every in-model run from outside the capture set (recursive feasibility).
No admissible bound (the state is in the capture set or, in a few states no in-model run
reaches, admissible inputs exist only strictly inside the bounds): eq. (4) fallback, ``u_L`` if
"brake and let every agent pass" has the larger time separation than
"accelerate and clear every zone first", else ``u_H``.

Robust use (measurement errors): the kernels take the ego state used for the BEFORE constraints
and the one used for the AFTER constraints separately, and the agent windows per zone computed by
the caller (:meth:`PlanSupervisor.decide_windows`); every constraint is monotone in those states
(order preservation), so evaluating each at its worst corner is the robust test. With equal ego
states and the windows of :meth:`PlanSupervisor.windows` it is the plain test.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import prange

from hmhs._jit import njit
from hmhs.errors import EstimatorError, ModelError, StateError, field_error
from hmhs.kinematics import (
    LongitudinalDynamics,
    band_window,
    check_accel_bounds,
    check_finite,
    check_interval,
    clip_speed,
    kernel_tolerances,
    nb_guard,
    speed_error,
    state_after,
    time_bounds,
    time_past,
    time_to,
)
from hmhs.sets import Set
from hmhs.supervisor.order import SupervisorDecision
from hmhs.tolerances import REL_TOL

__all__ = [
    "FAMILIES",
    "KERNELS",
    "PlanCaptureSet",
    "PlanDecision",
    "PlanSupervisor",
    "Zone",
    "decide_kernel",
    "margin_kernel",
    "plan_time",
    "validate_kernel",
    "windows_kernel",
]

_INF = math.inf
FAMILIES = ("constant", "switch-once")
KERNELS = ("fast", "reference")

# ego parameter layout: k1, k2, k3, vmin, vmax, u_low, u_high
_E_UL, _E_UH = 5, 6


# ----------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def _seg_time(c, k2, v, vmin, vmax, dp, past):
    if past:
        return time_past(c, k2, v, vmin, vmax, dp)
    return time_to(c, k2, v, vmin, vmax, dp)


@njit(cache=True)
def plan_time(e, p, v, u0, t0, u1, t1, u2, x, past):
    """Ego time at position ``x`` under "``u0`` for ``t0``, ``u1`` for ``t1``, then ``u2``".

    ``past=False``: first time ``p >= x`` (entry); ``past=True``: last time ``p <= x`` (exit,
    :func:`hmhs.kinematics.time_past`). Exact: closed form per constant-input segment, the state
    carried across segments with :func:`hmhs.kinematics.state_after`. ``t1 = inf`` means "``u1``
    forever"; ``t0 = 0`` or ``t1 = 0`` skip a segment.
    """
    k1, k2, k3, vmin, vmax = e[0], e[1], e[2], e[3], e[4]
    rel = x - p
    c = k1 * u0 - k3
    t = _seg_time(c, k2, v, vmin, vmax, rel, past)
    if t <= t0:
        return t
    dp, vn = state_after(c, k2, v, vmin, vmax, t0)
    rel = rel - dp
    base = t0
    if t1 > 0.0:
        c = k1 * u1 - k3
        t = _seg_time(c, k2, vn, vmin, vmax, rel, past)
        if t <= t1:
            return base + t
        dp, vn = state_after(c, k2, vn, vmin, vmax, t1)
        rel = rel - dp
        base = base + t1
    return base + _seg_time(k1 * u2 - k3, k2, vn, vmin, vmax, rel, past)


@njit(cache=True)
def _ptime(e, p, v, c0, t0, d0, v1, u1, t1, u2, x, past):
    """:func:`plan_time` with the first segment's end state ``(p + d0, v1)`` given (it is the
    same for every zone and plan of one decision), and the first segment's closed form skipped
    when ``x`` lies beyond ``p + d0`` (it cannot be reached in that segment)."""
    k1, k2, k3, vmin, vmax = e[0], e[1], e[2], e[3], e[4]
    rel = x - p
    if rel <= d0:
        t = _seg_time(c0, k2, v, vmin, vmax, rel, past)
        if t <= t0:
            return t
    rel = rel - d0
    base = t0
    vn = v1
    if t1 > 0.0:
        c = k1 * u1 - k3
        if t1 == _INF:
            return base + _seg_time(c, k2, vn, vmin, vmax, rel, past)
        dp, v2 = state_after(c, k2, vn, vmin, vmax, t1)
        if rel <= dp:
            t = _seg_time(c, k2, vn, vmin, vmax, rel, past)
            if t <= t1:
                return base + t
        rel = rel - dp
        base = base + t1
        vn = v2
    return base + _seg_time(k1 * u2 - k3, k2, vn, vmin, vmax, rel, past)


@njit(cache=True)
def _after(e, zl, pa, va, c0, t0, d0, v1, u1, t1, u2, t_out, m, atol, rtol):
    """AFTER: the ego enters ``Z0`` (at ``zl``) after the agent's latest exit, or never."""
    e_in = _ptime(e, pa, va, c0, t0, d0, v1, u1, t1, u2, zl, False)
    if e_in == _INF:
        return True
    if t_out == _INF:
        return False
    return e_in > t_out + m * nb_guard(t_out, atol, rtol)


@njit(cache=True)
def _before(e, zh, pb, vb, c0, t0, d0, v1, u1, t1, u2, t_in, m, atol, rtol):
    """BEFORE: the ego leaves ``Z0`` (at ``zh``) before the agent's earliest entry."""
    e_out = _ptime(e, pb, vb, c0, t0, d0, v1, u1, t1, u2, zh, True)
    if e_out == _INF:
        return False
    return t_in > e_out + m * nb_guard(e_out, atol, rtol)


@njit(cache=True)
def _plan_of(e, fam, j, S, dt):
    """``(u1, t1, u2)`` of plan ``j`` (``0..S+1``, aggressiveness nondecreasing in ``j``).

    ``fam = 0``: ``u_H`` for ``j`` steps then ``u_L`` (``j = S+1``: ``u_H`` forever);
    ``fam = 1``: ``u_L`` for ``S+1-j`` steps then ``u_H`` (``j = 0``: ``u_L`` forever).
    """
    ul, uh = e[_E_UL], e[_E_UH]
    if fam == 0:
        return uh, (_INF if j > S else j * dt), ul
    s = S + 1 - j
    return ul, (_INF if s > S else s * dt), uh


@njit(cache=True)
def _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b, u1,
             t1, u2, m, only):
    """Plan feasible on every active zone; ``only``: 0 both orders, 1 AFTER only, 2 BEFORE only."""
    atol, rtol = tol[0], tol[1]
    for z in range(zones.shape[0]):
        if not act[z]:
            continue
        if only != 2 and _after(e, zones[z, 0], pa, va, c0, t0, d0a, v1a, u1, t1, u2, t_out[z], m,
                                atol, rtol):
            continue
        if only != 1 and _before(e, zones[z, 1], pb, vb, c0, t0, d0b, v1b, u1, t1, u2, t_in[z], m,
                                 atol, rtol):
            continue
        return False
    return True


# per-zone flags of the two constant continuations (bits of ``fl``)
_AL, _BL, _AH, _BH = 1, 2, 4, 8
# scan points per side of the override with two or more active zones (bracket width (u_H-u_L)/_SCAN)
_SCAN = 32


@njit(cache=True)
def _family_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b, m,
               fam, S, dt, lo, hi, fl):
    """Smallest feasible plan index ``j`` of sub-family ``fam`` (switch-once), or -1.

    Per active zone: ``alpha`` = largest ``j`` with AFTER (a down-set in ``j``), ``beta`` =
    smallest ``j`` with BEFORE (an up-set); the endpoints ``j = 0`` (``u_L`` forever) and
    ``j = S+1`` (``u_H`` forever) are the constant continuations, already in ``fl``; the rest by
    bisection. Feasible ``j``: ``j <= alpha_z`` or ``j >= beta_z`` for every zone; the smallest is
    0 or one of the ``beta_z``. Each candidate is re-checked directly (``_plan_ok``) before it is
    returned. ``lo``, ``hi``: scratch (Z,) int.
    """
    atol, rtol = tol[0], tol[1]
    top = S + 1
    for z in range(zones.shape[0]):
        lo[z] = top  # free zone: every j satisfies it
        hi[z] = 0
        if not act[z] or fl[z] & _AH or fl[z] & _BL:
            continue  # the most aggressive plan enters after, or the least one clears first
        zl, zh = zones[z, 0], zones[z, 1]
        alpha = -1
        if fl[z] & _AL:  # largest j with AFTER; AFTER(top) is false
            good, bad = 0, top
            while bad - good > 1:
                mid = (good + bad) // 2
                a1, b1, a2 = _plan_of(e, fam, mid, S, dt)
                if _after(e, zl, pa, va, c0, t0, d0a, v1a, a1, b1, a2, t_out[z], m, atol, rtol):
                    good = mid
                else:
                    bad = mid
            alpha = good
        beta = top + 1
        if fl[z] & _BH:  # smallest j with BEFORE; BEFORE(0) is false
            good, bad = top, 0
            while good - bad > 1:
                mid = (good + bad) // 2
                a1, b1, a2 = _plan_of(e, fam, mid, S, dt)
                if _before(e, zh, pb, vb, c0, t0, d0b, v1b, a1, b1, a2, t_in[z], m, atol, rtol):
                    good = mid
                else:
                    bad = mid
            beta = good
        lo[z] = alpha
        hi[z] = beta
    # candidates: j = 0, then every beta_z
    for ci in range(-1, zones.shape[0]):
        if ci < 0:
            j = 0
        else:
            if not act[ci] or hi[ci] > top or hi[ci] == 0:
                continue
            j = hi[ci]
        ok = True
        for z in range(zones.shape[0]):
            if act[z] and not (j <= lo[z] or j >= hi[z]):
                ok = False
                break
        if ok:
            u1, t1, u2 = _plan_of(e, fam, j, S, dt)
            if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                        v1b, u1, t1, u2, m, 0):
                return j
    return -1


@njit(cache=True)
def _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u0, t0, m, kind, S, dt,
                lo, hi, fl):
    """``(ok, fam, j)``: "``u0`` for ``t0``, then a plan of the family" is feasible; the witness.

    ``kind = 0``: constants (with one zone, only the non-dominated "L: AFTER", "H: BEFORE", as
    :mod:`hmhs.supervisor.order`); ``kind = 1``: switch-once. Every plan of both families is
    between the constants in aggressiveness, so a zone where neither "u_L forever: AFTER" nor
    "u_H forever: BEFORE" holds rejects every plan at once.
    """
    ul, uh = e[_E_UL], e[_E_UH]
    atol, rtol = tol[0], tol[1]
    # the first segment ("u0 for t0") ends in the same state for every zone and plan
    c0 = e[0] * u0 - e[2]
    d0a, v1a = state_after(c0, e[1], va, e[3], e[4], t0)
    if pb == pa and vb == va:
        d0b, v1b = d0a, v1a
    else:
        d0b, v1b = state_after(c0, e[1], vb, e[3], e[4], t0)
    if kind == 0 and zones.shape[0] == 1:
        if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                uh, 0.0, ul, m, 1):
            return True, 0, 0
        if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                ul, 0.0, uh, m, 2):
            return True, 1, S + 1
        return False, -1, -1
    # the common case first: a constant continuation works (no flags needed)
    if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                uh, 0.0, ul, m, 0):
        return True, 0, 0
    if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                ul, 0.0, uh, m, 0):
        return True, 1, S + 1
    if kind == 0:
        return False, -1, -1
    for z in range(zones.shape[0]):
        fl[z] = 0
        if not act[z]:
            continue
        zl, zh = zones[z, 0], zones[z, 1]
        f = 0
        if _after(e, zl, pa, va, c0, t0, d0a, v1a, uh, 0.0, ul, t_out[z], m, atol, rtol):
            f |= _AL
        if _before(e, zh, pb, vb, c0, t0, d0b, v1b, ul, 0.0, uh, t_in[z], m, atol, rtol):
            f |= _BH
        if f == 0:
            return False, -1, -1
        if _before(e, zh, pb, vb, c0, t0, d0b, v1b, uh, 0.0, ul, t_in[z], m, atol, rtol):
            f |= _BL
        if _after(e, zl, pa, va, c0, t0, d0a, v1a, ul, 0.0, uh, t_out[z], m, atol, rtol):
            f |= _AH
        fl[z] = f
    for fam in range(2):
        j = _family_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                       v1b, m, fam, S, dt, lo, hi, fl)
        if j >= 0:
            return True, fam, j
    return False, -1, -1


@njit(cache=True)
def _active(zones, t_in, pb, act):
    """Zone active: its agent can still enter (``t_in < inf``) and the ego is not past it."""
    n = 0
    for z in range(zones.shape[0]):
        act[z] = t_in[z] < _INF and pb <= zones[z, 1]
        if act[z]:
            n += 1
    return n


@njit(cache=True)
def _bisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi, fl, good,
            bad, ud, below, res, fam, j):
    """Admissible end of a bisection between an admissible ``good`` (witness plan ``fam, j``)
    and ``bad`` on the predicate "admissible and on the ``below`` (``u < ud``) / above side of
    ``ud``". Switch-once: the witness of ``good`` is tried first (one plan instead of a search)."""
    while abs(bad - good) > res:
        mid = 0.5 * (good + bad)
        if mid == good or mid == bad:
            break
        side = mid < ud if below else mid > ud
        ok = False
        if side:
            if kind == 1 and fam >= 0:
                c0 = e[0] * mid - e[2]
                d0a, v1a = state_after(c0, e[1], va, e[3], e[4], dt)
                d0b, v1b = state_after(c0, e[1], vb, e[3], e[4], dt)
                u1, t1, u2 = _plan_of(e, fam, j, S, dt)
                ok = _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, dt, d0a, v1a,
                              d0b, v1b, u1, t1, u2, 2.0, 0)
            if not ok:
                ok, f2, j2 = _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, mid, dt,
                                         2.0, kind, S, dt, lo, hi, fl)
                if ok:
                    fam, j = f2, j2
        if ok:
            good = mid
        else:
            bad = mid
    return good


@njit(cache=True)
def _admissible_at(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, bound, at_bound, kind, S,
                   dt, lo, hi, fl):
    """:func:`_admissible` of "``u`` for ``dt``" (``m = 2``), reusing ``at_bound`` (its result at
    the input bound ``bound``, computed once per decision) when ``u`` is that bound."""
    if u == bound:
        return at_bound
    return _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, 2.0, kind, S, dt,
                       lo, hi, fl)


@njit(cache=True)
def _decide_core(e, tol, zones, t_in, t_out, pb, vb, pa, va, ud, dt, kind, S, res, act, lo, hi,
                 fl):
    """``(u, overridden)`` from the windows and the two ego states (module docstring)."""
    n_act = _active(zones, t_in, pb, act)
    if n_act == 0:
        return ud, False
    if _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ud, dt, 2.0, kind, S, dt,
                   lo, hi, fl)[0]:
        return ud, False
    ul, uh = e[_E_UL], e[_E_UH]
    has_low, fam_l, j_l = _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ul, dt,
                                      2.0, kind, S, dt, lo, hi, fl)
    has_high, fam_h, j_h = _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, uh, dt,
                                       2.0, kind, S, dt, lo, hi, fl)
    # brackets [good, bad] per side: good admissible (its witness plan), bad past the boundary
    # (the bisection's predicate is "admissible and on this side of ud"). One active zone: the
    # admissible set is [u_L, u*] ∪ [u**, u_H] (order preservation: module docstring), so the
    # brackets are the bounds, as in supervisor.order (identical decisions for N = 1).
    g_l, b_l, g_h, b_h = ul, uh, uh, ul
    if n_act >= 2 and (has_low or has_high):
        # Several zones: the admissible set is a union of intervals and may have gaps, and an
        # island may lie on a side whose end is not admissible. Scan outward from ud on both
        # sides at once, step (u_H - u_L)/_SCAN, and stop at the first round with a hit: the
        # input returned is then the nearest admissible one up to one step (islands narrower
        # than a step between two scan points may be missed). Without an admissible end the
        # state is outside the guarantee (along an in-model run from outside the capture set
        # the first input of the witness plan's tail, u_L or u_H, stays admissible) and eq. (4)
        # applies below.
        step = (uh - ul) / _SCAN
        hit_l = False
        hit_h = False
        k = 1
        while not (hit_l or hit_h) and k <= _SCAN:
            u = max(ud - k * step, ul)
            if u < ud:
                ok, f2, j2 = _admissible_at(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u,
                                            ul, (has_low, fam_l, j_l), kind, S, dt, lo, hi, fl)
                if ok:
                    g_l, b_l, fam_l, j_l, hit_l = u, ud - (k - 1) * step, f2, j2, True
            u = min(ud + k * step, uh)
            if u > ud:
                ok, f2, j2 = _admissible_at(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u,
                                            uh, (has_high, fam_h, j_h), kind, S, dt, lo, hi, fl)
                if ok:
                    g_h, b_h, fam_h, j_h, hit_h = u, ud + (k - 1) * step, f2, j2, True
            k += 1
        # a side without a hit in the rounds scanned is farther than the hit: drop it
        has_low = hit_l
        has_high = hit_h
    u_star = ul
    if has_low:
        u_star = _bisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi,
                         fl, g_l, b_l, ud, True, res, fam_l, j_l)
    u_2star = uh
    if has_high:
        u_2star = _bisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi,
                          fl, g_h, b_h, ud, False, res, fam_h, j_h)
    if has_low and has_high:
        if ud - u_star <= u_2star - ud:
            return u_star, True
        return u_2star, True
    if has_low:
        return u_star, True
    if has_high:
        return u_2star, True
    # eq. (4) fallback: the constant extreme with the larger worst-case time separation
    sep_after = _INF
    sep_before = _INF
    for z in range(zones.shape[0]):
        if not act[z]:
            continue
        e_in = plan_time(e, pa, va, ul, dt, ul, 0.0, ul, zones[z, 0], False)
        s_a = _INF if e_in == _INF else e_in - t_out[z]
        e_out = plan_time(e, pb, vb, uh, dt, uh, 0.0, uh, zones[z, 1], True)
        s_b = -_INF if e_out == _INF else t_in[z] - e_out
        sep_after = min(sep_after, s_a)
        sep_before = min(sep_before, s_b)
    if sep_after >= sep_before:
        return ul, True
    return uh, True


@njit(cache=True)
def _slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u0, t0, u1, t1, u2):
    """Seconds of slack of a plan: min over active zones of the better of AFTER and BEFORE."""
    worst = _INF
    for z in range(zones.shape[0]):
        if not act[z]:
            continue
        e_in = plan_time(e, pa, va, u0, t0, u1, t1, u2, zones[z, 0], False)
        s_a = _INF if e_in == _INF else (-_INF if t_out[z] == _INF else e_in - t_out[z])
        e_out = plan_time(e, pb, vb, u0, t0, u1, t1, u2, zones[z, 1], True)
        s_b = -_INF if e_out == _INF else t_in[z] - e_out
        worst = min(worst, max(s_a, s_b))
    return worst


@njit(cache=True)
def _margin(e, tol, zones, t_in, t_out, pb, vb, pa, va, u, dt, kind, S, act, lo, hi, fl):
    """Slack (s) of the best known plan "u, then π": the witness of admissibility if any, else
    the better of the two constant continuations (negative: no feasible plan)."""
    if _active(zones, t_in, pb, act) == 0:
        return _INF
    ul, uh = e[_E_UL], e[_E_UH]
    best = max(_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, uh, 0.0, ul),
               _slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, ul, 0.0, uh))
    ok, fam, j = _admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, 2.0, kind,
                             S, dt, lo, hi, fl)
    if ok:
        u1, t1, u2 = _plan_of(e, fam, j, S, dt)
        best = max(best, _slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, u1, t1, u2))
    return best


@njit(cache=True)
def _validate(e, agents, tol, x):
    """Clip speeds in place; error code 0 ok, else ``1 + column`` of the first bad entry."""
    for c in range(x.shape[0]):
        if c % 2 == 0:
            if not math.isfinite(x[c]):
                return 1 + c
        else:
            i = (c - 1) // 2
            if i == 0:
                vc = clip_speed(x[c], e[3], e[4], tol[2])
            else:
                vc = clip_speed(x[c], agents[i - 1, 3], agents[i - 1, 4], tol[2 + i])
            if math.isnan(vc):
                return 1 + c
            x[c] = vc
    return 0


@njit(cache=True)
def _windows(agents, zone_agent, zones, acc, est, x, t_in, t_out):
    """Lemma 1 band windows of every zone from the state and the per-agent estimate rows."""
    for z in range(zones.shape[0]):
        i = zone_agent[z]
        r = est[i]
        ta, tb = band_window(agents[i], x[2 + 2 * i], x[3 + 2 * i], zones[z, 2], zones[z, 3],
                             acc[i, r, 0], acc[i, r, 1])
        t_in[z] = ta
        t_out[z] = tb


@njit(cache=True)
def _windows_batch(agents, zone_agent, zones, acc, est, states, t_in, t_out):
    for k in range(states.shape[0]):
        _windows(agents, zone_agent, zones, acc, est[k], states[k], t_in[k], t_out[k])


@njit(cache=True)
def _check_est(acc_n, est):
    for i in range(est.shape[0]):
        if est[i] < 0 or est[i] >= acc_n[i]:
            return i
    return -1


_CHUNK = 256  # states per parallel task: scratch arrays are allocated once per chunk


_PARALLEL_MIN = 4096  # below this many states the thread start-up costs more than it saves


@njit(cache=True)
def _decide_chunk(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S,
                  res, out_u, out_o, codes, start, stop):
    nz = zones.shape[0]
    x = np.empty(states.shape[1])
    t_in = np.empty(nz)
    t_out = np.empty(nz)
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    for k in range(start, stop):
        codes[k] = 0
        bad = _check_est(acc_n, est[k])
        if bad >= 0:
            codes[k] = 1000 + bad
            continue
        x[:] = states[k]
        code = _validate(e, agents, tol, x)
        if code != 0:
            codes[k] = code
            continue
        u = ud[k]
        if not (u >= e[_E_UL] and u <= e[_E_UH]):
            codes[k] = 999
            continue
        _windows(agents, zone_agent, zones, acc, est[k], x, t_in, t_out)
        uu, oo = _decide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], u, dt,
                              kind, S, res, act, lo, hi, fl)
        out_u[k] = uu
        out_o[k] = oo


@njit(cache=True, parallel=True)
def _decide_batch_par(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                      S, res, out_u, out_o, codes):
    n = states.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _decide_chunk(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                      S, res, out_u, out_o, codes, c * _CHUNK, min(n, (c + 1) * _CHUNK))


def _decide_batch(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S,
                  res, out_u, out_o, codes):
    args = (e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S, res,
            out_u, out_o, codes)
    if states.shape[0] >= _PARALLEL_MIN:
        _decide_batch_par(*args)
    else:
        _decide_chunk(*args, 0, states.shape[0])


@njit(cache=True)
def _decide_windows_batch(e, tol, zones, t_in, t_out, eb, ea, ud, dt, kind, S, res, out_u, out_o,
                          out_m, margin):
    nz = zones.shape[0]
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    for k in range(ud.shape[0]):
        u, o = _decide_core(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                            ea[k, 1], ud[k], dt, kind, S, res, act, lo, hi, fl)
        out_u[k] = u
        out_o[k] = o
        if margin:
            out_m[k] = _margin(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                               ea[k, 1], u, dt, kind, S, act, lo, hi, fl)


@njit(cache=True)
def _decide_one(e, agents, tol, zone_agent, zones, acc, est, x, ud, dt, kind, S, res, t_in,
                t_out, act, lo, hi, fl):
    code = _validate(e, agents, tol, x)
    if code != 0:
        return math.nan, False, code
    if not (ud >= e[_E_UL] and ud <= e[_E_UH]):
        return math.nan, False, 999
    _windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
    u, o = _decide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], ud, dt, kind, S, res,
                        act, lo, hi, fl)
    return u, o, 0


@njit(cache=True)
def _contains_const1(e, tol, zones, t_in, t_out, p, v):
    """One zone, constant family, no prefix: ``Pre_L ∩ Pre_H`` with the ``time_bounds``
    shortcuts of :mod:`hmhs.pre.order` (same comparisons, same guard)."""
    if not (t_in[0] < _INF and p <= zones[0, 1]):
        return False
    atol, rtol = tol[0], tol[1]
    k1, k2, k3, vmin, vmax = e[0], e[1], e[2], e[3], e[4]
    # AFTER under u_L: the ego enters after t_out (+ one guard band) -> not captured
    c = k1 * e[_E_UL] - k3
    dp = zones[0, 0] - p
    thr = t_out[0] + nb_guard(t_out[0], atol, rtol)
    lo1, hi1 = time_bounds(c, k2, v, vmin, vmax, dp)
    if lo1 > thr:
        return False
    if not hi1 <= thr and time_to(c, k2, v, vmin, vmax, dp) > thr:
        return False
    # BEFORE under u_H: the agent arrives after the ego's exit (+ one guard band)
    c = k1 * e[_E_UH] - k3
    dp = zones[0, 1] - p
    lo1, hi1 = time_bounds(c, k2, v, vmin, vmax, dp)
    ta = t_in[0]
    if ta <= lo1 + nb_guard(lo1, atol, rtol):
        return True
    if ta > hi1 + nb_guard(hi1, atol, rtol):
        return False
    t1 = time_to(c, k2, v, vmin, vmax, dp)
    return ta <= t1 + nb_guard(t1, atol, rtol)


@njit(cache=True)
def _contains_chunk(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes,
                    start, stop):
    nz = zones.shape[0]
    # one zone, constant family, no stopping vehicle: the Prop. 15 comparisons with shortcuts
    one = kind == 0 and nz == 1 and e[3] > 0.0 and agents[zone_agent[0], 3] > 0.0
    x = np.empty(states.shape[1])
    t_in = np.empty(nz)
    t_out = np.empty(nz)
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    for k in range(start, stop):
        x[:] = states[k]
        codes[k] = _validate(e, agents, tol, x)
        if codes[k] != 0:
            continue
        _windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
        if one:
            out[k] = _contains_const1(e, tol, zones, t_in, t_out, x[0], x[1])
            continue
        if _active(zones, t_in, x[0], act) == 0:
            out[k] = False
            continue
        ok = _admissible(e, tol, zones, act, t_in, t_out, x[0], x[1], x[0], x[1], e[_E_UL],
                         0.0, 1.0, kind, S, dt, lo, hi, fl)[0]
        out[k] = not ok


@njit(cache=True, parallel=True)
def _contains_par(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    n = states.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _contains_chunk(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out,
                        codes, c * _CHUNK, min(n, (c + 1) * _CHUNK))


def _contains_batch(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    args = (e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes)
    if states.shape[0] >= _PARALLEL_MIN:
        _contains_par(*args)
    else:
        _contains_chunk(*args, 0, states.shape[0])


# ----------------------------------------------------------------------------------------------
# fast kernels: the same decisions and sets, bit for bit, with fewer closed-form evaluations
# ----------------------------------------------------------------------------------------------
# The kernels above are the reference. The fast ones evaluate each zone's four
# constant-continuation predicates once (:func:`_fadmissible`) and differ in the switch-once
# search of a sub-family (:func:`_family_ok`): its per-zone bisections run lazily, all of them
# one step per round, and the search stops with "no plan" as soon as the gaps the brackets
# already guarantee cover every plan but the two constant continuations. Every bisection makes
# the reference's probes (the same closed forms on the same arguments) in the reference's
# order, so when it is finished its result is the reference's; and "no plan" is returned only
# where the reference's candidate test rejects every candidate. tests/test_plans_kernels.py
# checks the two paths for equality.


@njit(cache=True, inline="always")
def _fstep(e, after, x, p, v, c0, t0, d0, v1, tc, m, atol, rtol, fam, S, dt, good, bad):
    """One step of the bisection of :func:`_family_ok` for one zone (``after``: the bracket
    ``good < bad`` of ``alpha``, else ``bad < good`` of ``beta``): the reference's probe at
    ``(good + bad) // 2``. Returns the new ``(good, bad)``."""
    mid = (good + bad) // 2
    u1, t1, u2 = _plan_of(e, fam, mid, S, dt)
    if after:
        ok = _after(e, x, p, v, c0, t0, d0, v1, u1, t1, u2, tc, m, atol, rtol)
    else:
        ok = _before(e, x, p, v, c0, t0, d0, v1, u1, t1, u2, tc, m, atol, rtol)
    if ok:
        return mid, bad
    return good, mid


@njit(cache=True)
def _fcover(part, brk, top, guaranteed):
    """Whether per-zone gaps cover every ``j`` in ``1..top-1``. A zone's gap is
    ``alpha < j < beta``; from its brackets (``brk[z] = a_good, a_bad, b_good, b_bad``,
    ``a_good <= alpha < a_bad``, ``b_bad < beta <= b_good``) it contains ``[a_bad, b_bad]``
    (``guaranteed``) and lies inside ``[a_good + 1, b_good - 1]`` (otherwise)."""
    cur = 1  # every j in 1..cur-1 is covered
    grew = True
    while grew and cur < top:
        grew = False
        for z in range(part.shape[0]):
            if not part[z]:
                continue
            if guaranteed:
                lo_z, hi_z = brk[z, 1], brk[z, 3]
            else:
                lo_z, hi_z = brk[z, 0] + 1, brk[z, 2] - 1
            if lo_z <= cur and hi_z >= cur:
                cur = hi_z + 1
                grew = True
    return cur >= top


@njit(cache=True)
def _ffamily_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b, m,
                fam, S, dt, lo, hi, fl, part, brk):
    """:func:`_family_ok` with lazy bisections (section comment above): rounds of one step of
    every unfinished bisection until the guaranteed gaps cover ``1..top-1`` (return -1: every
    ``j`` there fails the reference's interval test, and ``j = 0``, ``j = top`` are the
    constant continuations whose direct check failed before the search) or the largest
    possible gaps do not (then every bisection is finished and the reference's candidate test
    runs on the same ``alpha_z``, ``beta_z``). ``part`` (Z,) bool, ``brk`` (Z, 4) int:
    scratch."""
    atol, rtol = tol[0], tol[1]
    top = S + 1
    n_part = 0
    for z in range(zones.shape[0]):
        lo[z] = top
        hi[z] = 0
        part[z] = act[z] and not (fl[z] & _AH or fl[z] & _BL)
        if not part[z]:
            continue
        n_part += 1
        # brackets; no AFTER flag: alpha = -1 exactly; no BEFORE flag: beta = top + 1 exactly
        if fl[z] & _AL:
            brk[z, 0], brk[z, 1] = 0, top
        else:
            brk[z, 0], brk[z, 1] = -1, 0
        if fl[z] & _BH:
            brk[z, 2], brk[z, 3] = top, 0
        else:
            brk[z, 2], brk[z, 3] = top + 1, top
    exact = n_part == 0
    while not exact:
        if _fcover(part, brk, top, True):
            return -1
        if not _fcover(part, brk, top, False):
            exact = True  # finish every bisection in this pass
        for z in range(zones.shape[0]):
            if not part[z]:
                continue
            while brk[z, 1] - brk[z, 0] > 1:
                brk[z, 0], brk[z, 1] = _fstep(e, True, zones[z, 0], pa, va, c0, t0, d0a, v1a,
                                              t_out[z], m, atol, rtol, fam, S, dt, brk[z, 0],
                                              brk[z, 1])
                if not exact:
                    break
            while brk[z, 2] - brk[z, 3] > 1:
                brk[z, 2], brk[z, 3] = _fstep(e, False, zones[z, 1], pb, vb, c0, t0, d0b, v1b,
                                              t_in[z], m, atol, rtol, fam, S, dt, brk[z, 2],
                                              brk[z, 3])
                if not exact:
                    break
    for z in range(zones.shape[0]):
        if part[z]:
            lo[z] = brk[z, 0]
            hi[z] = brk[z, 2]
    # the reference's candidates in its order (j = 0, then each beta_z), j = 0 and j = top
    # left out: the constant continuations, whose direct check (the same operations) failed
    for ci in range(zones.shape[0]):
        if not act[ci] or hi[ci] >= top or hi[ci] == 0:
            continue
        j = hi[ci]
        ok = True
        for z in range(zones.shape[0]):
            if act[z] and not (j <= lo[z] or j >= hi[z]):
                ok = False
                break
        if ok:
            u1, t1, u2 = _plan_of(e, fam, j, S, dt)
            if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                        v1b, u1, t1, u2, m, 0):
                return j
    return -1


@njit(cache=True)
def _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u0, t0, m, kind, S, dt,
                 lo, hi, fl, part, brk):
    """:func:`_admissible` with the lazy sub-family search :func:`_ffamily_ok`, and the
    constant-continuation predicates evaluated once for both the common-case checks and the
    flags (the same predicates in the same order)."""
    ul, uh = e[_E_UL], e[_E_UH]
    atol, rtol = tol[0], tol[1]
    # the first segment ("u0 for t0") ends in the same state for every zone and plan
    c0 = e[0] * u0 - e[2]
    d0a, v1a = state_after(c0, e[1], va, e[3], e[4], t0)
    if pb == pa and vb == va:
        d0b, v1b = d0a, v1a
    else:
        d0b, v1b = state_after(c0, e[1], vb, e[3], e[4], t0)
    if kind == 0 and zones.shape[0] == 1:
        if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                uh, 0.0, ul, m, 1):
            return True, 0, 0
        if _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                ul, 0.0, uh, m, 2):
            return True, 1, S + 1
        return False, -1, -1
    # the common case first: a constant continuation works (no flags needed). The four
    # constant-continuation predicates of each zone evaluated here are kept (in brk, scratch
    # until the search) for the flags below: the reference evaluates them again.
    for z in range(zones.shape[0]):
        for k in range(4):
            brk[z, k] = -1  # k: 0 "u_L: AFTER", 1 "u_L: BEFORE", 2 "u_H: AFTER", 3 "u_H: BEFORE"
    for tail in range(2):
        u1, u2 = (uh, ul) if tail == 0 else (ul, uh)
        ok = True
        for z in range(zones.shape[0]):
            if not act[z]:
                continue
            r = _after(e, zones[z, 0], pa, va, c0, t0, d0a, v1a, u1, 0.0, u2, t_out[z], m, atol,
                       rtol)
            brk[z, 2 * tail] = 1 if r else 0
            if r:
                continue
            r = _before(e, zones[z, 1], pb, vb, c0, t0, d0b, v1b, u1, 0.0, u2, t_in[z], m, atol,
                        rtol)
            brk[z, 2 * tail + 1] = 1 if r else 0
            if r:
                continue
            ok = False
            break
        if ok:
            return (True, 0, 0) if tail == 0 else (True, 1, S + 1)
    if kind == 0:
        return False, -1, -1
    for z in range(zones.shape[0]):
        fl[z] = 0
        if not act[z]:
            continue
        zl, zh = zones[z, 0], zones[z, 1]
        f = 0
        if brk[z, 0] < 0:
            brk[z, 0] = 1 if _after(e, zl, pa, va, c0, t0, d0a, v1a, uh, 0.0, ul, t_out[z], m,
                                    atol, rtol) else 0
        if brk[z, 0] == 1:
            f |= _AL
        if brk[z, 3] < 0:
            brk[z, 3] = 1 if _before(e, zh, pb, vb, c0, t0, d0b, v1b, ul, 0.0, uh, t_in[z], m,
                                     atol, rtol) else 0
        if brk[z, 3] == 1:
            f |= _BH
        if f == 0:
            return False, -1, -1
        if brk[z, 1] < 0:
            brk[z, 1] = 1 if _before(e, zh, pb, vb, c0, t0, d0b, v1b, uh, 0.0, ul, t_in[z], m,
                                     atol, rtol) else 0
        if brk[z, 1] == 1:
            f |= _BL
        if brk[z, 2] < 0:
            brk[z, 2] = 1 if _after(e, zl, pa, va, c0, t0, d0a, v1a, ul, 0.0, uh, t_out[z], m,
                                    atol, rtol) else 0
        if brk[z, 2] == 1:
            f |= _AH
        fl[z] = f
    for fam in range(2):
        j = _ffamily_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                        v1b, m, fam, S, dt, lo, hi, fl, part, brk)
        if j >= 0:
            return True, fam, j
    return False, -1, -1


@njit(cache=True)
def _fwork(nz):
    """Scratch of the fast kernels: ``(part, brk)`` of :func:`_ffamily_ok`."""
    return np.empty(nz, dtype=np.bool_), np.empty((nz, 4), dtype=np.int64)


@njit(cache=True)
def _fbisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi, fl, good,
             bad, ud, below, res, fam, j, part, brk):
    """:func:`_bisect` on :func:`_fadmissible`."""
    while abs(bad - good) > res:
        mid = 0.5 * (good + bad)
        if mid == good or mid == bad:
            break
        side = mid < ud if below else mid > ud
        ok = False
        if side:
            if kind == 1 and fam >= 0:
                c0 = e[0] * mid - e[2]
                d0a, v1a = state_after(c0, e[1], va, e[3], e[4], dt)
                d0b, v1b = state_after(c0, e[1], vb, e[3], e[4], dt)
                u1, t1, u2 = _plan_of(e, fam, j, S, dt)
                ok = _plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, dt, d0a, v1a,
                              d0b, v1b, u1, t1, u2, 2.0, 0)
            if not ok:
                ok, f2, j2 = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, mid,
                                          dt, 2.0, kind, S, dt, lo, hi, fl, part, brk)
                if ok:
                    fam, j = f2, j2
        if ok:
            good = mid
        else:
            bad = mid
    return good


@njit(cache=True)
def _fdecide_core(e, tol, zones, t_in, t_out, pb, vb, pa, va, ud, dt, kind, S, res, act, lo, hi,
                  fl, part, brk):
    """:func:`_decide_core` on the fast kernels (identical decisions)."""
    n_act = _active(zones, t_in, pb, act)
    if n_act == 0:
        return ud, False
    if _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ud, dt, 2.0, kind, S, dt,
                    lo, hi, fl, part, brk)[0]:
        return ud, False
    ul, uh = e[_E_UL], e[_E_UH]
    has_low, fam_l, j_l = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ul, dt,
                                       2.0, kind, S, dt, lo, hi, fl, part, brk)
    has_high, fam_h, j_h = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, uh, dt,
                                        2.0, kind, S, dt, lo, hi, fl, part, brk)
    g_l, b_l, g_h, b_h = ul, uh, uh, ul
    if n_act >= 2 and (has_low or has_high):
        step = (uh - ul) / _SCAN
        hit_l = False
        hit_h = False
        k = 1
        while not (hit_l or hit_h) and k <= _SCAN:
            u = max(ud - k * step, ul)
            if u < ud:
                if u == ul:
                    ok, f2, j2 = has_low, fam_l, j_l
                else:
                    ok, f2, j2 = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u,
                                              dt, 2.0, kind, S, dt, lo, hi, fl, part, brk)
                if ok:
                    g_l, b_l, fam_l, j_l, hit_l = u, ud - (k - 1) * step, f2, j2, True
            u = min(ud + k * step, uh)
            if u > ud:
                if u == uh:
                    ok, f2, j2 = has_high, fam_h, j_h
                else:
                    ok, f2, j2 = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u,
                                              dt, 2.0, kind, S, dt, lo, hi, fl, part, brk)
                if ok:
                    g_h, b_h, fam_h, j_h, hit_h = u, ud + (k - 1) * step, f2, j2, True
            k += 1
        has_low = hit_l
        has_high = hit_h
    u_star = ul
    if has_low:
        u_star = _fbisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi,
                          fl, g_l, b_l, ud, True, res, fam_l, j_l, part, brk)
    u_2star = uh
    if has_high:
        u_2star = _fbisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi,
                           fl, g_h, b_h, ud, False, res, fam_h, j_h, part, brk)
    if has_low and has_high:
        if ud - u_star <= u_2star - ud:
            return u_star, True
        return u_2star, True
    if has_low:
        return u_star, True
    if has_high:
        return u_2star, True
    sep_after = _INF
    sep_before = _INF
    for z in range(zones.shape[0]):
        if not act[z]:
            continue
        e_in = plan_time(e, pa, va, ul, dt, ul, 0.0, ul, zones[z, 0], False)
        s_a = _INF if e_in == _INF else e_in - t_out[z]
        e_out = plan_time(e, pb, vb, uh, dt, uh, 0.0, uh, zones[z, 1], True)
        s_b = -_INF if e_out == _INF else t_in[z] - e_out
        sep_after = min(sep_after, s_a)
        sep_before = min(sep_before, s_b)
    if sep_after >= sep_before:
        return ul, True
    return uh, True


@njit(cache=True)
def _fmargin(e, tol, zones, t_in, t_out, pb, vb, pa, va, u, dt, kind, S, act, lo, hi, fl, part,
             brk):
    """:func:`_margin` on the fast kernels."""
    if _active(zones, t_in, pb, act) == 0:
        return _INF
    ul, uh = e[_E_UL], e[_E_UH]
    best = max(_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, uh, 0.0, ul),
               _slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, ul, 0.0, uh))
    ok, fam, j = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, 2.0, kind,
                              S, dt, lo, hi, fl, part, brk)
    if ok:
        u1, t1, u2 = _plan_of(e, fam, j, S, dt)
        best = max(best, _slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, u1, t1, u2))
    return best


@njit(cache=True)
def _fdecide_chunk(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S,
                   res, out_u, out_o, codes, start, stop):
    nz = zones.shape[0]
    x = np.empty(states.shape[1])
    t_in = np.empty(nz)
    t_out = np.empty(nz)
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    part, brk = _fwork(nz)
    for k in range(start, stop):
        codes[k] = 0
        bad = _check_est(acc_n, est[k])
        if bad >= 0:
            codes[k] = 1000 + bad
            continue
        x[:] = states[k]
        code = _validate(e, agents, tol, x)
        if code != 0:
            codes[k] = code
            continue
        u = ud[k]
        if not (u >= e[_E_UL] and u <= e[_E_UH]):
            codes[k] = 999
            continue
        _windows(agents, zone_agent, zones, acc, est[k], x, t_in, t_out)
        uu, oo = _fdecide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], u, dt, kind, S,
                               res, act, lo, hi, fl, part, brk)
        out_u[k] = uu
        out_o[k] = oo


@njit(cache=True, parallel=True)
def _fdecide_batch_par(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                       S, res, out_u, out_o, codes):
    n = states.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _fdecide_chunk(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                       S, res, out_u, out_o, codes, c * _CHUNK, min(n, (c + 1) * _CHUNK))


def _fdecide_batch(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S,
                   res, out_u, out_o, codes):
    args = (e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S, res,
            out_u, out_o, codes)
    if states.shape[0] >= _PARALLEL_MIN:
        _fdecide_batch_par(*args)
    else:
        _fdecide_chunk(*args, 0, states.shape[0])


@njit(cache=True)
def _fdecide_windows_batch(e, tol, zones, t_in, t_out, eb, ea, ud, dt, kind, S, res, out_u,
                           out_o, out_m, margin):
    nz = zones.shape[0]
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    part, brk = _fwork(nz)
    for k in range(ud.shape[0]):
        u, o = _fdecide_core(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                             ea[k, 1], ud[k], dt, kind, S, res, act, lo, hi, fl, part, brk)
        out_u[k] = u
        out_o[k] = o
        if margin:
            out_m[k] = _fmargin(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                                ea[k, 1], u, dt, kind, S, act, lo, hi, fl, part, brk)


@njit(cache=True)
def _fdecide_one(e, agents, tol, zone_agent, zones, acc, est, x, ud, dt, kind, S, res, t_in,
                 t_out, act, lo, hi, fl, part, brk):
    code = _validate(e, agents, tol, x)
    if code != 0:
        return math.nan, False, code
    if not (ud >= e[_E_UL] and ud <= e[_E_UH]):
        return math.nan, False, 999
    _windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
    u, o = _fdecide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], ud, dt, kind, S, res,
                         act, lo, hi, fl, part, brk)
    return u, o, 0


@njit(cache=True)
def _fcontains_chunk(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes,
                     start, stop):
    nz = zones.shape[0]
    one = kind == 0 and nz == 1 and e[3] > 0.0 and agents[zone_agent[0], 3] > 0.0
    x = np.empty(states.shape[1])
    t_in = np.empty(nz)
    t_out = np.empty(nz)
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    part, brk = _fwork(nz)
    for k in range(start, stop):
        x[:] = states[k]
        codes[k] = _validate(e, agents, tol, x)
        if codes[k] != 0:
            continue
        _windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
        if one:
            out[k] = _contains_const1(e, tol, zones, t_in, t_out, x[0], x[1])
            continue
        if _active(zones, t_in, x[0], act) == 0:
            out[k] = False
            continue
        ok = _fadmissible(e, tol, zones, act, t_in, t_out, x[0], x[1], x[0], x[1], e[_E_UL], 0.0,
                          1.0, kind, S, dt, lo, hi, fl, part, brk)[0]
        out[k] = not ok


@njit(cache=True, parallel=True)
def _fcontains_par(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    n = states.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _fcontains_chunk(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out,
                         codes, c * _CHUNK, min(n, (c + 1) * _CHUNK))


def _fcontains_batch(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    args = (e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes)
    if states.shape[0] >= _PARALLEL_MIN:
        _fcontains_par(*args)
    else:
        _fcontains_chunk(*args, 0, states.shape[0])


# ----------------------------------------------------------------------------------------------
# API
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Zone:
    """One conflict zone for the kernels: ``agent`` index, ego interval, agent interval (m)."""

    agent: int
    ego: tuple[float, float]
    other: tuple[float, float]


@dataclass(frozen=True)
class PlanDecision(SupervisorDecision):
    """A supervisor decision with its safety margin.

    Attributes
    ----------
    u : float
        Input to hold for the next step.
    overridden : bool
        ``u_desired`` was not admissible.
    margin : float
        Seconds of slack of the best known plan "``u``, then a plan of the family" over every
        active zone (``inf``: no active zone; negative: no feasible plan, the state is in the
        capture set).
    """

    u: float
    overridden: bool
    margin: float


class PlanSupervisor:
    """Sampled-time supervisor for one ego vehicle and N agents (module docstring).

    Parameters
    ----------
    ego : LongitudinalDynamics
        The controlled vehicle.
    u_bounds : (float, float)
        Its input range ``[u_L, u_H]``.
    agents : sequence of LongitudinalDynamics
        The N uncontrolled vehicles (their input is their acceleration).
    zones : sequence of Zone
        Conflict zones (several per agent allowed).
    accel_bounds : sequence (one per agent) of mapping frozenset[str] -> (a_low, a_high)
        Acceleration bounds per estimate of each agent; pass those of ``Reach(q̂)`` (Lemma 1).
    dt : float
        Sampling period, ``> 0``.
    family : {"constant", "switch-once"}
        Plan family ``F``.
    horizon : float
        Horizon (s) of the switch-once family: ``S = ceil(horizon / dt)`` switch steps.
    u_resolution : float, optional
        Bisection resolution of the override (relative to ``u_H − u_L``); default ``REL_TOL``
        for ``"constant"`` (as :class:`~hmhs.supervisor.order.OrderSupervisor`), ``1e-4`` for
        ``"switch-once"`` (each bisection step there is a plan search).
    kernels : {"fast", "reference"}
        ``"fast"`` (default): each zone's constant-continuation predicates evaluated once, and
        the switch-once search runs its per-zone bisections lazily and stops as soon as their
        gaps rule out every plan; ``"reference"``: every bisection run to the end. Both make
        the same closed-form evaluations wherever the result depends on them, so they give the
        same decisions and sets bit for bit; the reference is kept for that check and for
        benchmarks.
    """

    def __init__(
        self,
        ego: LongitudinalDynamics,
        u_bounds: tuple[float, float],
        agents: Sequence[LongitudinalDynamics],
        zones: Sequence[Zone],
        accel_bounds: Sequence[Mapping[frozenset[str], tuple[float, float]]],
        dt: float,
        family: str = "constant",
        horizon: float = 60.0,
        u_resolution: float | None = None,
        *,
        kernels: str = "fast",
    ) -> None:
        if kernels not in KERNELS:
            raise field_error(ModelError, "kernels", f"must be one of {list(KERNELS)}", kernels)
        if not isinstance(ego, LongitudinalDynamics):
            raise field_error(ModelError, "ego", "must be a LongitudinalDynamics", type(ego).__name__)
        ul, uh = check_interval(ModelError, "u_bounds", u_bounds)
        agents = tuple(agents)
        if not agents:
            raise field_error(ModelError, "agents", "must hold at least one agent")
        for i, a in enumerate(agents):
            if not isinstance(a, LongitudinalDynamics):
                raise field_error(ModelError, f"agents[{i}]", "must be a LongitudinalDynamics",
                                  type(a).__name__)
        zones = tuple(zones)
        if not zones:
            raise field_error(ModelError, "zones", "must hold at least one conflict zone")
        for k, z in enumerate(zones):
            if not isinstance(z, Zone) or not 0 <= z.agent < len(agents):
                raise field_error(ModelError, f"zones[{k}]",
                                  f"must be a Zone with agent in [0, {len(agents) - 1}]", z)
        dt = check_finite(ModelError, "dt", dt)
        if dt <= 0:
            raise field_error(ModelError, "dt", "must be > 0", dt)
        if family not in FAMILIES:
            raise field_error(ModelError, "family", f"must be one of {list(FAMILIES)}", family)
        horizon = check_finite(ModelError, "horizon", horizon)
        if horizon < 0:
            raise field_error(ModelError, "horizon", "must be >= 0", horizon)
        if len(accel_bounds) != len(agents):
            raise field_error(ModelError, "accel_bounds", f"must hold {len(agents)} mappings",
                              len(accel_bounds))
        estimates: list[tuple[frozenset[str], ...]] = []
        rows: list[list[tuple[float, float]]] = []
        for i, mapping in enumerate(accel_bounds):
            if not isinstance(mapping, Mapping) or not mapping:
                raise field_error(ModelError, f"accel_bounds[{i}]",
                                  "must be a non-empty mapping estimate -> (lo, hi)", mapping)
            keys: list[frozenset[str]] = []
            vals: list[tuple[float, float]] = []
            for key, value in mapping.items():
                if isinstance(key, str) or not isinstance(key, Iterable):
                    raise field_error(ModelError, f"accel_bounds[{i}]",
                                      "keys must be sets of modes", key)
                keys.append(frozenset(key))
                vals.append(check_accel_bounds(value, f"accel_bounds[{i}][{sorted(key)}]"))
            estimates.append(tuple(keys))
            rows.append(vals)
        m = max(len(r) for r in rows)
        acc = np.zeros((len(agents), m, 2))
        for i, r in enumerate(rows):
            acc[i, : len(r)] = r
        self.ego = ego
        self.u_bounds = (ul, uh)
        self.agents = agents
        self.zones = zones
        self.dt = dt
        self.family = family
        self.horizon = horizon
        self.horizon_steps = int(math.ceil(horizon / dt - REL_TOL * horizon / dt)) if horizon else 0
        self.estimates: tuple[tuple[frozenset[str], ...], ...] = tuple(estimates)
        self._index = [{q: j for j, q in enumerate(keys)} for keys in estimates]
        self._kind = FAMILIES.index(family)
        if u_resolution is None:
            u_resolution = REL_TOL if family == "constant" else 1e-4
        self._res = float(u_resolution) * (uh - ul)
        self._e = np.array([*ego.params, ul, uh])
        self._agents = np.array([a.params for a in agents], dtype=np.float64).reshape(-1, 5)
        self._tol = kernel_tolerances(ego, *agents)
        self._za = np.array([z.agent for z in zones], dtype=np.int64)
        self._zones = np.array([[*z.ego, *z.other] for z in zones], dtype=np.float64)
        self._acc = acc
        self._acc_n = np.array([len(r) for r in rows], dtype=np.int64)
        nz = len(zones)
        self._scratch = (np.empty(nz), np.empty(nz), np.empty(nz, dtype=np.bool_),
                         np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64),
                         np.empty(nz, dtype=np.int64))
        self._sets: dict[tuple[int, ...], PlanCaptureSet] = {}
        self.kernels = kernels
        self._fast = kernels == "fast"
        self._work = _fwork(nz)
        # N = 1, one zone, constant family, no stopping vehicle: this is Prop. 15 exactly, and
        # the two-agent kernels (one fused pass, two array arguments) are the fastest form of it
        # (tests check the generic kernels against them: identical decisions and sets)
        self._prop15 = None
        if (family == "constant" and len(agents) == 1 and nz == 1 and ego.vmin > 0
                and agents[0].vmin > 0 and u_resolution == REL_TOL):
            from hmhs.pre.order import TwoAgentGame
            from hmhs.supervisor.order import OrderSupervisor

            z = zones[0]
            game = TwoAgentGame(ego, ul, uh, z.ego, agents[0], z.other)
            self._prop15 = OrderSupervisor(game, dict(zip(estimates[0], rows[0], strict=True)),
                                           dt)

    # --- helpers ---------------------------------------------------------------------------

    @property
    def state_dim(self) -> int:
        """``2 N + 2``: ``(p0, v0, p1, v1, ..., pN, vN)``."""
        return 2 * len(self.agents) + 2

    def kernel_arrays(self) -> dict[str, Any]:
        """The packed arguments of :func:`windows_kernel`, :func:`decide_kernel` and
        :func:`margin_kernel` (for a caller that fuses the decision into its own numba kernel,
        e.g. ``hmhs.integrations.sumo``): ``e`` (ego parameters and input bounds), ``agents``,
        ``tol``, ``zone_agent``, ``zones``, ``acc`` (bounds per agent and estimate row),
        ``kind`` (family code), ``horizon_steps`` and ``resolution`` (of the bisection)."""
        return {"e": self._e, "agents": self._agents, "tol": self._tol, "zone_agent": self._za,
                "zones": self._zones, "acc": self._acc, "kind": self._kind,
                "horizon_steps": self.horizon_steps, "resolution": self._res}

    def estimate_index(self, estimate: Sequence[Iterable[str]]) -> np.ndarray:
        """Per-agent row indices (into :attr:`estimates`) of a joint estimate."""
        if isinstance(estimate, (str, frozenset, set)) or len(estimate) != len(self.agents):
            raise field_error(EstimatorError, "estimate",
                              f"must be a tuple of {len(self.agents)} per-agent mode sets",
                              estimate)
        out = np.empty(len(self.agents), dtype=np.int64)
        for i, q in enumerate(estimate):
            key = q if isinstance(q, frozenset) else frozenset(q)
            try:
                out[i] = self._index[i][key]
            except KeyError:
                raise field_error(EstimatorError, f"estimate[{i}]",
                                  "is not one of the agent's estimates", sorted(key)) from None
        return out

    def accel_rows(self, estimate_index: Any) -> np.ndarray:
        """Acceleration bounds ``(..., N, 2)`` of per-agent estimate rows ``(..., N)`` (the
        Lemma 1 bands the supervisor uses; public for the robust decisions of
        :mod:`hmhs.supervisor.robust`)."""
        idx = np.asarray(estimate_index, dtype=np.int64)
        if idx.shape[-1:] != (len(self.agents),):
            raise field_error(StateError, "estimate_index",
                              f"must have shape (..., {len(self.agents)})", idx.shape)
        return self._acc[np.arange(len(self.agents)), idx]

    @property
    def prop15(self) -> Any:
        """The two-agent ``OrderSupervisor`` this supervisor decides with when it is Prop. 15
        exactly (N = 1, one zone, constant family, moving vehicles), else None."""
        return self._prop15

    def _state(self, state: Any, field: str = "state") -> np.ndarray:
        x = np.array(state, dtype=np.float64).reshape(-1)
        if x.shape != (self.state_dim,):
            raise field_error(StateError, field, f"must have {self.state_dim} entries "
                              "(p0, v0, p1, v1, ...)", np.shape(state))
        return x

    def _raise(self, code: int, x: np.ndarray, ud: float, field: str = "state") -> None:
        if code >= 1000:
            i = code - 1000
            raise field_error(StateError, f"estimate_index[..., {i}]",
                              f"must be in [0, {len(self.estimates[i]) - 1}]")
        if code == 999:
            raise field_error(StateError, "u_desired", f"must be finite and in [u_low, u_high] = "
                              f"[{self.u_bounds[0]}, {self.u_bounds[1]}]", float(ud))
        col = code - 1
        if col % 2 == 0:
            raise field_error(StateError, f"{field}[{col}]", "must be finite", float(x[col]))
        i = (col - 1) // 2
        dyn = self.ego if i == 0 else self.agents[i - 1]
        raise speed_error(f"{field}[{col}]", dyn, float(x[col]))

    # --- windows and decisions -------------------------------------------------------------

    def windows(self, estimate: Sequence[Iterable[str]], state: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-zone agent windows ``(t_in, t_out)`` (Lemma 1 bands) at ``state``."""
        x = self._state(state)
        code = _validate(self._e, self._agents, self._tol, x)
        if code:
            self._raise(code, self._state(state), 0.0)
        t_in, t_out = np.empty(len(self.zones)), np.empty(len(self.zones))
        _windows(self._agents, self._za, self._zones, self._acc, self.estimate_index(estimate), x,
                 t_in, t_out)
        return t_in, t_out

    def windows_batch(self, estimate_index: Any, states: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`windows` for ``(n, N)`` estimate rows and ``(n, 2N+2)`` states (unvalidated
        speeds are not clipped: pass states the closed loop produced)."""
        x = np.ascontiguousarray(states, dtype=np.float64)
        idx = np.ascontiguousarray(estimate_index, dtype=np.int64)
        n = x.shape[0]
        t_in, t_out = np.empty((n, len(self.zones))), np.empty((n, len(self.zones)))
        _windows_batch(self._agents, self._za, self._zones, self._acc, idx, x, t_in, t_out)
        return t_in, t_out

    def decide(self, estimate: Sequence[Iterable[str]], state: Any, u_desired: float
               ) -> SupervisorDecision:
        """The input to hold for the next ``dt`` (module docstring)."""
        if self._prop15 is not None and type(estimate) is tuple and len(estimate) == 1:
            return self._prop15.decide(estimate[0], state, u_desired)  # Prop. 15 fast path
        est = self.estimate_index(estimate)
        x = self._state(state)
        x0 = x.copy()
        ud = float(u_desired)
        if self._fast:
            u, o, code = _fdecide_one(self._e, self._agents, self._tol, self._za, self._zones,
                                      self._acc, est, x, ud, self.dt, self._kind,
                                      self.horizon_steps, self._res, *self._scratch, *self._work)
        else:
            u, o, code = _decide_one(self._e, self._agents, self._tol, self._za, self._zones,
                                     self._acc, est, x, ud, self.dt, self._kind,
                                     self.horizon_steps, self._res, *self._scratch)
        if code:
            self._raise(code, x0, ud)
        return SupervisorDecision(float(u), bool(o))

    def decide_windows(self, t_in: Any, t_out: Any, ego_before: tuple[float, float],
                       ego_after: tuple[float, float], u_desired: float, *,
                       margin: bool = True) -> PlanDecision:
        """Decision from caller-computed windows and separate ego states (robust use);
        ``margin=False`` skips the margin search (``margin`` is then NaN).

        Parameters
        ----------
        t_in, t_out : (Z,) float
            Each zone's agent window (earliest entry, latest exit, s from now).
        ego_before : (p, v)
            Ego state for the BEFORE constraints (robust: the lowest, slowest corner).
        ego_after : (p, v)
            Ego state for the AFTER constraints (robust: the highest, fastest corner).
        u_desired : float
        """
        ti = np.ascontiguousarray(t_in, dtype=np.float64).reshape(-1)
        to = np.ascontiguousarray(t_out, dtype=np.float64).reshape(-1)
        nz = len(self.zones)
        if ti.shape != (nz,) or to.shape != (nz,) or np.any(np.isnan(ti)) or np.any(np.isnan(to)):
            raise field_error(StateError, "t_in, t_out", f"must be {nz} non-NaN times each")
        pb, vb = self._ego_state(ego_before, "ego_before")
        pa, va = self._ego_state(ego_after, "ego_after")
        ud = float(u_desired)
        ul, uh = self.u_bounds
        if not ul <= ud <= uh:
            self._raise(999, np.zeros(1), ud)
        t1, t2, act, lo, hi, fl = self._scratch
        if self._fast:
            u, o = _fdecide_core(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, ud,
                                 self.dt, self._kind, self.horizon_steps, self._res, act, lo, hi,
                                 fl, *self._work)
            mg = _fmargin(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, u, self.dt,
                          self._kind, self.horizon_steps, act, lo, hi, fl,
                          *self._work) if margin else math.nan
        else:
            u, o = _decide_core(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, ud,
                                self.dt, self._kind, self.horizon_steps, self._res, act, lo, hi,
                                fl)
            mg = _margin(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, u, self.dt,
                         self._kind, self.horizon_steps, act, lo, hi, fl) if margin else math.nan
        return PlanDecision(float(u), bool(o), float(mg))

    def decide_windows_batch(self, t_in: Any, t_out: Any, ego_before: Any, ego_after: Any,
                             u_desired: Any, *, margin: bool = False
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Vectorised :meth:`decide_windows`: ``(u, overridden, margin or None)``, shape ``(n,)``.

        Parameters
        ----------
        t_in, t_out : (n, Z) float
        ego_before, ego_after : (n, 2) float
            ``(p, v)`` per state (speeds within the ego's bounds, clipped within the slack).
        u_desired : (n,) float
        margin : bool
            Also return the margin of each applied input (costs one more plan search).
        """
        nz = len(self.zones)
        ti = np.ascontiguousarray(t_in, dtype=np.float64)
        to = np.ascontiguousarray(t_out, dtype=np.float64)
        ud = np.ascontiguousarray(u_desired, dtype=np.float64).reshape(-1)
        n = ud.shape[0]
        if ti.shape != (n, nz) or to.shape != (n, nz) or np.isnan(ti).any() or np.isnan(to).any():
            raise field_error(StateError, "t_in, t_out", f"must be non-NaN arrays of shape ({n}, {nz})",
                              (ti.shape, to.shape))
        ul, uh = self.u_bounds
        bad = ~((ud >= ul) & (ud <= uh))
        if bad.any():
            self._raise(999, np.zeros(1), float(ud[bad][0]))
        ego = []
        for name, arr in (("ego_before", ego_before), ("ego_after", ego_after)):
            a = np.array(arr, dtype=np.float64)
            if a.shape != (n, 2) or not np.isfinite(a).all():
                raise field_error(StateError, name, f"must be finite, shape ({n}, 2)", a.shape)
            slack = self._tol[2]
            if ((a[:, 1] < self.ego.vmin - slack) | (a[:, 1] > self.ego.vmax + slack)).any():
                k = int(np.flatnonzero((a[:, 1] < self.ego.vmin - slack)
                                       | (a[:, 1] > self.ego.vmax + slack))[0])
                raise speed_error(f"{name}[{k}, 1]", self.ego, float(a[k, 1]))
            a[:, 1] = np.clip(a[:, 1], self.ego.vmin, self.ego.vmax)
            ego.append(a)
        out_u = np.empty(n)
        out_o = np.empty(n, dtype=np.bool_)
        out_m = np.empty(n)
        kern = _fdecide_windows_batch if self._fast else _decide_windows_batch
        kern(self._e, self._tol, self._zones, ti, to, ego[0], ego[1], ud, self.dt, self._kind,
             self.horizon_steps, self._res, out_u, out_o, out_m, bool(margin))
        return out_u, out_o, (out_m if margin else None)

    def _ego_state(self, value: Any, field: str) -> tuple[float, float]:
        try:
            p, v = (float(s) for s in value)
        except (TypeError, ValueError):
            raise field_error(StateError, field, "must be (p, v)", value) from None
        if not math.isfinite(p):
            raise field_error(StateError, f"{field}[0]", "must be finite", p)
        vc = clip_speed(v, self.ego.vmin, self.ego.vmax, self._tol[2])
        if math.isnan(vc):
            raise speed_error(f"{field}[1]", self.ego, v)
        return p, vc

    def decide_full(self, estimate: Sequence[Iterable[str]], state: Any, u_desired: float
                    ) -> PlanDecision:
        """:meth:`decide` plus the safety margin of the applied input (seconds)."""
        x = self._state(state)
        t_in, t_out = self.windows(estimate, x)
        return self.decide_windows(t_in, t_out, (x[0], x[1]), (x[0], x[1]), u_desired)

    def decide_batch(self, estimate_index: Any, states: Any, u_desired: Any
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`decide`: ``(u, overridden)`` arrays of shape ``(n,)``.

        Parameters
        ----------
        estimate_index : int array (n, N)
            Per state and agent, the row into :attr:`estimates` ``[agent]``.
        states : float array (n, 2N+2)
        u_desired : float array (n,)
        """
        x = np.ascontiguousarray(states, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.state_dim:
            raise field_error(StateError, "states", f"must have shape (n, {self.state_dim})",
                              x.shape)
        n = x.shape[0]
        idx = np.asarray(estimate_index)
        if idx.ndim == 1 and len(self.agents) == 1:
            idx = idx[:, None]
        if idx.shape != (n, len(self.agents)) or not np.issubdtype(idx.dtype, np.integer):
            raise field_error(StateError, "estimate_index",
                              f"must be an integer array of shape ({n}, {len(self.agents)})",
                              (idx.shape, str(idx.dtype)))
        ud = np.ascontiguousarray(u_desired, dtype=np.float64)
        if ud.shape != (n,):
            raise field_error(StateError, "u_desired", f"must have shape ({n},)", ud.shape)
        if self._prop15 is not None:
            return self._prop15.decide_batch(idx[:, 0], x, ud)
        out_u = np.empty(n)
        out_o = np.empty(n, dtype=np.bool_)
        codes = np.empty(n, dtype=np.int64)
        kern = _fdecide_batch if self._fast else _decide_batch
        kern(self._e, self._agents, self._tol, self._za, self._zones, self._acc, self._acc_n,
             np.ascontiguousarray(idx, dtype=np.int64), x, ud, self.dt, self._kind,
             self.horizon_steps, self._res, out_u, out_o, codes)
        bad = np.flatnonzero(codes)
        if bad.size:
            i = int(bad[0])
            self._raise(int(codes[i]), x[i], float(ud[i]), field=f"states[{i}]")
        return out_u, out_o

    def capture_set(self, estimate: Sequence[Iterable[str]]) -> PlanCaptureSet:
        """The capture set of a joint estimate: states from which no plan of the family is
        feasible (Lemma 1 bands of each agent's ``Reach(q̂_i)``)."""
        key = tuple(int(i) for i in self.estimate_index(estimate))
        if key not in self._sets:
            self._sets[key] = PlanCaptureSet(self, np.array(key, dtype=np.int64))
        return self._sets[key]


#: Public names of the kernels behind :meth:`PlanSupervisor.windows` (``windows_kernel(agents,
#: zone_agent, zones, acc, est_rows, x, t_in, t_out)``) and :meth:`PlanSupervisor.decide_windows`
#: (``decide_kernel(e, tol, zones, t_in, t_out, pb, vb, pa, va, u_desired, dt, kind, S, res, act,
#: lo, hi, fl) -> (u, overridden)``, ``margin_kernel(..., u, dt, kind, S, act, lo, hi, fl)``);
#: arguments from :meth:`PlanSupervisor.kernel_arrays`, scratch arrays of length Z. Unvalidated:
#: the caller passes finite states with speeds in range and ``u_desired`` in the input bounds,
#: as ``validate_kernel(e, agents, tol, x)`` checks them (speeds clipped in place within the
#: kernels' slack; 0, or ``1 + column`` of the first bad entry).
validate_kernel = _validate
windows_kernel = _windows
decide_kernel = _decide_core
margin_kernel = _margin


class PlanCaptureSet(Set):
    """Capture set of one joint estimate for :class:`PlanSupervisor` (closed; see module doc).

    For one zone and the ``"constant"`` family it is ``Pre_L ∩ Pre_H`` of Prop. 15, evaluated
    with the same comparisons as :class:`hmhs.pre.order.OrderCaptureSet`.
    """

    def __init__(self, supervisor: PlanSupervisor, est: np.ndarray) -> None:
        self._sup = supervisor
        self._est = est

    @property
    def dim(self) -> int:
        return self._sup.state_dim

    def contains(self, points: Any) -> np.ndarray:
        """Membership of states ``(..., 2N+2)``; bool array of shape ``(...)``."""
        s = self._sup
        arr = np.asarray(points, dtype=np.float64)
        if arr.ndim == 0 or arr.shape[-1] != s.state_dim:
            raise field_error(StateError, "states", f"must have shape (..., {s.state_dim})",
                              arr.shape)
        if s._prop15 is not None:
            return s._prop15.capture_set(s.estimates[0][self._est[0]]).contains(arr)
        shape = arr.shape[:-1]
        flat = np.ascontiguousarray(arr.reshape(-1, s.state_dim))
        out = np.empty(flat.shape[0], dtype=np.bool_)
        codes = np.empty(flat.shape[0], dtype=np.int64)
        kern = _fcontains_batch if s._fast else _contains_batch
        kern(s._e, s._agents, s._tol, s._za, s._zones, s._acc, self._est, flat, s._kind,
             s.horizon_steps, s.dt, out, codes)
        bad = np.flatnonzero(codes)
        if bad.size:
            i = int(bad[0])
            s._raise(int(codes[i]), flat[i], 0.0, field=f"states[{i}]")
        return out.reshape(shape)

    def is_empty(self) -> bool:
        """Never empty: it contains the conflict zones at every admissible speed."""
        return False

    def __repr__(self) -> str:
        est = [sorted(self._sup.estimates[i][j]) for i, j in enumerate(self._est)]
        return f"PlanCaptureSet(family={self._sup.family!r}, estimate={est})"
