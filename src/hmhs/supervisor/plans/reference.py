"""The reference kernels of the plan families (``hmhs.supervisor.plans``): the direct
implementation of every admissibility test, kept as the definition the fast kernels are tested
against bit for bit (``PlanSupervisor(kernels="reference")``).

The ego parameter vector ``e`` (``k1, k2, k3, vmin, vmax, u_low, u_high``) is laid out here, its
indices named ``E_UL``, ``E_UH``."""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hmhs._jit import njit
from hmhs.kinematics import (
    band_window,
    clip_speed,
    nb_guard,
    state_after,
    time_bounds,
    time_past,
    time_to,
)

_INF = math.inf

# ego parameter layout: k1, k2, k3, vmin, vmax, u_low, u_high
E_UL, E_UH = 5, 6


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
def ref_after(e, zl, pa, va, c0, t0, d0, v1, u1, t1, u2, t_out, m, atol, rtol):
    """AFTER: the ego enters ``Z0`` (at ``zl``) after the agent's latest exit, or never."""
    e_in = _ptime(e, pa, va, c0, t0, d0, v1, u1, t1, u2, zl, False)
    if e_in == _INF:
        return True
    if t_out == _INF:
        return False
    return e_in > t_out + m * nb_guard(t_out, atol, rtol)


@njit(cache=True)
def ref_before(e, zh, pb, vb, c0, t0, d0, v1, u1, t1, u2, t_in, m, atol, rtol):
    """BEFORE: the ego leaves ``Z0`` (at ``zh``) before the agent's earliest entry."""
    e_out = _ptime(e, pb, vb, c0, t0, d0, v1, u1, t1, u2, zh, True)
    if e_out == _INF:
        return False
    return t_in > e_out + m * nb_guard(e_out, atol, rtol)


@njit(cache=True)
def ref_plan_of(e, fam, j, S, dt):
    """``(u1, t1, u2)`` of plan ``j`` (``0..S+1``, aggressiveness nondecreasing in ``j``).

    ``fam = 0``: ``u_H`` for ``j`` steps then ``u_L`` (``j = S+1``: ``u_H`` forever);
    ``fam = 1``: ``u_L`` for ``S+1-j`` steps then ``u_H`` (``j = 0``: ``u_L`` forever).
    """
    ul, uh = e[E_UL], e[E_UH]
    if fam == 0:
        return uh, (_INF if j > S else j * dt), ul
    s = S + 1 - j
    return ul, (_INF if s > S else s * dt), uh


@njit(cache=True)
def ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b, u1,
             t1, u2, m, only):
    """Plan feasible on every active zone; ``only``: 0 both orders, 1 AFTER only, 2 BEFORE only."""
    atol, rtol = tol[0], tol[1]
    for z in range(zones.shape[0]):
        if not act[z]:
            continue
        if only != 2 and ref_after(e, zones[z, 0], pa, va, c0, t0, d0a, v1a, u1, t1, u2, t_out[z], m,
                                atol, rtol):
            continue
        if only != 1 and ref_before(e, zones[z, 1], pb, vb, c0, t0, d0b, v1b, u1, t1, u2, t_in[z], m,
                                 atol, rtol):
            continue
        return False
    return True


# per-zone flags of the two constant continuations (bits of ``fl``)
AL, BL, AH, BH = 1, 2, 4, 8
# scan points per side of the override with two or more active zones (bracket width (u_H-u_L)/SCAN)
SCAN = 32


@njit(cache=True)
def ref_family_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b, m,
               fam, S, dt, lo, hi, fl):
    """Smallest feasible plan index ``j`` of sub-family ``fam`` (switch-once), or -1.

    Per active zone: ``alpha`` = largest ``j`` with AFTER (a down-set in ``j``), ``beta`` =
    smallest ``j`` with BEFORE (an up-set); the endpoints ``j = 0`` (``u_L`` forever) and
    ``j = S+1`` (``u_H`` forever) are the constant continuations, already in ``fl``; the rest by
    bisection. Feasible ``j``: ``j <= alpha_z`` or ``j >= beta_z`` for every zone; the smallest is
    0 or one of the ``beta_z``. Each candidate is re-checked directly (``ref_plan_ok``) before it is
    returned. ``lo``, ``hi``: scratch (Z,) int.
    """
    atol, rtol = tol[0], tol[1]
    top = S + 1
    for z in range(zones.shape[0]):
        lo[z] = top  # free zone: every j satisfies it
        hi[z] = 0
        if not act[z] or fl[z] & AH or fl[z] & BL:
            continue  # the most aggressive plan enters after, or the least one clears first
        zl, zh = zones[z, 0], zones[z, 1]
        alpha = -1
        if fl[z] & AL:  # largest j with AFTER; AFTER(top) is false
            good, bad = 0, top
            while bad - good > 1:
                mid = (good + bad) // 2
                a1, b1, a2 = ref_plan_of(e, fam, mid, S, dt)
                if ref_after(e, zl, pa, va, c0, t0, d0a, v1a, a1, b1, a2, t_out[z], m, atol, rtol):
                    good = mid
                else:
                    bad = mid
            alpha = good
        beta = top + 1
        if fl[z] & BH:  # smallest j with BEFORE; BEFORE(0) is false
            good, bad = top, 0
            while good - bad > 1:
                mid = (good + bad) // 2
                a1, b1, a2 = ref_plan_of(e, fam, mid, S, dt)
                if ref_before(e, zh, pb, vb, c0, t0, d0b, v1b, a1, b1, a2, t_in[z], m, atol, rtol):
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
            u1, t1, u2 = ref_plan_of(e, fam, j, S, dt)
            if ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                        v1b, u1, t1, u2, m, 0):
                return j
    return -1


@njit(cache=True)
def ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u0, t0, m, kind, S, dt,
                lo, hi, fl):
    """``(ok, fam, j)``: "``u0`` for ``t0``, then a plan of the family" is feasible; the witness.

    ``kind = 0``: constants (with one zone, only the non-dominated "L: AFTER", "H: BEFORE", as
    :mod:`hmhs.supervisor.order`); ``kind = 1``: switch-once. Every plan of both families is
    between the constants in aggressiveness, so a zone where neither "u_L forever: AFTER" nor
    "u_H forever: BEFORE" holds rejects every plan at once.
    """
    ul, uh = e[E_UL], e[E_UH]
    atol, rtol = tol[0], tol[1]
    # the first segment ("u0 for t0") ends in the same state for every zone and plan
    c0 = e[0] * u0 - e[2]
    d0a, v1a = state_after(c0, e[1], va, e[3], e[4], t0)
    if pb == pa and vb == va:
        d0b, v1b = d0a, v1a
    else:
        d0b, v1b = state_after(c0, e[1], vb, e[3], e[4], t0)
    if kind == 0 and zones.shape[0] == 1:
        if ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                uh, 0.0, ul, m, 1):
            return True, 0, 0
        if ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                ul, 0.0, uh, m, 2):
            return True, 1, S + 1
        return False, -1, -1
    # the common case first: a constant continuation works (no flags needed)
    if ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
                uh, 0.0, ul, m, 0):
        return True, 0, 0
    if ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b, v1b,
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
        if ref_after(e, zl, pa, va, c0, t0, d0a, v1a, uh, 0.0, ul, t_out[z], m, atol, rtol):
            f |= AL
        if ref_before(e, zh, pb, vb, c0, t0, d0b, v1b, ul, 0.0, uh, t_in[z], m, atol, rtol):
            f |= BH
        if f == 0:
            return False, -1, -1
        if ref_before(e, zh, pb, vb, c0, t0, d0b, v1b, uh, 0.0, ul, t_in[z], m, atol, rtol):
            f |= BL
        if ref_after(e, zl, pa, va, c0, t0, d0a, v1a, ul, 0.0, uh, t_out[z], m, atol, rtol):
            f |= AH
        fl[z] = f
    for fam in range(2):
        j = ref_family_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                       v1b, m, fam, S, dt, lo, hi, fl)
        if j >= 0:
            return True, fam, j
    return False, -1, -1


@njit(cache=True)
def ref_active(zones, t_in, pb, act):
    """Zone active: its agent can still enter (``t_in < inf``) and the ego is not past it."""
    n = 0
    for z in range(zones.shape[0]):
        act[z] = t_in[z] < _INF and pb <= zones[z, 1]
        if act[z]:
            n += 1
    return n


@njit(cache=True)
def ref_bisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi, fl, good,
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
                u1, t1, u2 = ref_plan_of(e, fam, j, S, dt)
                ok = ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, dt, d0a, v1a,
                              d0b, v1b, u1, t1, u2, 2.0, 0)
            if not ok:
                ok, f2, j2 = ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, mid, dt,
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
    """:func:`ref_admissible` of "``u`` for ``dt``" (``m = 2``), reusing ``at_bound`` (its result at
    the input bound ``bound``, computed once per decision) when ``u`` is that bound."""
    if u == bound:
        return at_bound
    return ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, 2.0, kind, S, dt,
                       lo, hi, fl)


@njit(cache=True)
def ref_decide_core(e, tol, zones, t_in, t_out, pb, vb, pa, va, ud, dt, kind, S, res, act, lo, hi,
                 fl):
    """``(u, overridden)`` from the windows and the two ego states (module docstring)."""
    n_act = ref_active(zones, t_in, pb, act)
    if n_act == 0:
        return ud, False
    if ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ud, dt, 2.0, kind, S, dt,
                   lo, hi, fl)[0]:
        return ud, False
    ul, uh = e[E_UL], e[E_UH]
    has_low, fam_l, j_l = ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ul, dt,
                                      2.0, kind, S, dt, lo, hi, fl)
    has_high, fam_h, j_h = ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, uh, dt,
                                       2.0, kind, S, dt, lo, hi, fl)
    # brackets [good, bad] per side: good admissible (its witness plan), bad past the boundary
    # (the bisection's predicate is "admissible and on this side of ud"). One active zone: the
    # admissible set is [u_L, u*] ∪ [u**, u_H] (order preservation: module docstring), so the
    # brackets are the bounds, as in supervisor.order (identical decisions for N = 1).
    g_l, b_l, g_h, b_h = ul, uh, uh, ul
    if n_act >= 2 and (has_low or has_high):
        # Several zones: the admissible set is a union of intervals and may have gaps, and an
        # island may lie on a side whose end is not admissible. Scan outward from ud on both
        # sides at once, step (u_H - u_L)/SCAN, and stop at the first round with a hit: the
        # input returned is then the nearest admissible one up to one step (islands narrower
        # than a step between two scan points may be missed). Without an admissible end the
        # state is outside the guarantee (along an in-model run from outside the capture set
        # the first input of the witness plan's tail, u_L or u_H, stays admissible) and eq. (4)
        # applies below.
        step = (uh - ul) / SCAN
        hit_l = False
        hit_h = False
        k = 1
        while not (hit_l or hit_h) and k <= SCAN:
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
        u_star = ref_bisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi,
                         fl, g_l, b_l, ud, True, res, fam_l, j_l)
    u_2star = uh
    if has_high:
        u_2star = ref_bisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi,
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
def ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u0, t0, u1, t1, u2):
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
def ref_margin(e, tol, zones, t_in, t_out, pb, vb, pa, va, u, dt, kind, S, act, lo, hi, fl):
    """Slack (s) of the best known plan "u, then π": the witness of admissibility if any, else
    the better of the two constant continuations (negative: no feasible plan)."""
    if ref_active(zones, t_in, pb, act) == 0:
        return _INF
    ul, uh = e[E_UL], e[E_UH]
    best = max(ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, uh, 0.0, ul),
               ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, ul, 0.0, uh))
    ok, fam, j = ref_admissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, 2.0, kind,
                             S, dt, lo, hi, fl)
    if ok:
        u1, t1, u2 = ref_plan_of(e, fam, j, S, dt)
        best = max(best, ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, u1, t1, u2))
    return best


@njit(cache=True)
def ref_validate(e, agents, tol, x):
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
def ref_windows(agents, zone_agent, zones, acc, est, x, t_in, t_out):
    """Lemma 1 band windows of every zone from the state and the per-agent estimate rows."""
    for z in range(zones.shape[0]):
        i = zone_agent[z]
        r = est[i]
        ta, tb = band_window(agents[i], x[2 + 2 * i], x[3 + 2 * i], zones[z, 2], zones[z, 3],
                             acc[i, r, 0], acc[i, r, 1])
        t_in[z] = ta
        t_out[z] = tb


@njit(cache=True)
def ref_windows_batch(agents, zone_agent, zones, acc, est, states, t_in, t_out):
    for k in range(states.shape[0]):
        ref_windows(agents, zone_agent, zones, acc, est[k], states[k], t_in[k], t_out[k])


@njit(cache=True)
def ref_check_est(acc_n, est):
    for i in range(est.shape[0]):
        if est[i] < 0 or est[i] >= acc_n[i]:
            return i
    return -1


CHUNK = 256  # states per parallel task: scratch arrays are allocated once per chunk


PARALLEL_MIN = 4096  # below this many states the thread start-up costs more than it saves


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
        bad = ref_check_est(acc_n, est[k])
        if bad >= 0:
            codes[k] = 1000 + bad
            continue
        x[:] = states[k]
        code = ref_validate(e, agents, tol, x)
        if code != 0:
            codes[k] = code
            continue
        u = ud[k]
        if not (u >= e[E_UL] and u <= e[E_UH]):
            codes[k] = 999
            continue
        ref_windows(agents, zone_agent, zones, acc, est[k], x, t_in, t_out)
        uu, oo = ref_decide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], u, dt,
                              kind, S, res, act, lo, hi, fl)
        out_u[k] = uu
        out_o[k] = oo


@njit(cache=True, parallel=True)
def _decide_batch_par(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                      S, res, out_u, out_o, codes):
    n = states.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _decide_chunk(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                      S, res, out_u, out_o, codes, c * CHUNK, min(n, (c + 1) * CHUNK))


def ref_decide_batch(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S,
                  res, out_u, out_o, codes):
    args = (e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S, res,
            out_u, out_o, codes)
    if states.shape[0] >= PARALLEL_MIN:
        _decide_batch_par(*args)
    else:
        _decide_chunk(*args, 0, states.shape[0])


@njit(cache=True)
def ref_decide_windows_batch(e, tol, zones, t_in, t_out, eb, ea, ud, dt, kind, S, res, out_u, out_o,
                          out_m, margin):
    nz = zones.shape[0]
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    for k in range(ud.shape[0]):
        u, o = ref_decide_core(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                            ea[k, 1], ud[k], dt, kind, S, res, act, lo, hi, fl)
        out_u[k] = u
        out_o[k] = o
        if margin:
            out_m[k] = ref_margin(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                               ea[k, 1], u, dt, kind, S, act, lo, hi, fl)


@njit(cache=True)
def ref_decide_one(e, agents, tol, zone_agent, zones, acc, est, x, ud, dt, kind, S, res, t_in,
                t_out, act, lo, hi, fl):
    code = ref_validate(e, agents, tol, x)
    if code != 0:
        return math.nan, False, code
    if not (ud >= e[E_UL] and ud <= e[E_UH]):
        return math.nan, False, 999
    ref_windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
    u, o = ref_decide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], ud, dt, kind, S, res,
                        act, lo, hi, fl)
    return u, o, 0


@njit(cache=True)
def ref_contains_const1(e, tol, zones, t_in, t_out, p, v):
    """One zone, constant family, no prefix: ``Pre_L ∩ Pre_H`` with the ``time_bounds``
    shortcuts of :mod:`hmhs.pre.order` (same comparisons, same guard)."""
    if not (t_in[0] < _INF and p <= zones[0, 1]):
        return False
    atol, rtol = tol[0], tol[1]
    k1, k2, k3, vmin, vmax = e[0], e[1], e[2], e[3], e[4]
    # AFTER under u_L: the ego enters after t_out (+ one guard band) -> not captured
    c = k1 * e[E_UL] - k3
    dp = zones[0, 0] - p
    thr = t_out[0] + nb_guard(t_out[0], atol, rtol)
    lo1, hi1 = time_bounds(c, k2, v, vmin, vmax, dp)
    if lo1 > thr:
        return False
    if not hi1 <= thr and time_to(c, k2, v, vmin, vmax, dp) > thr:
        return False
    # BEFORE under u_H: the agent arrives after the ego's exit (+ one guard band)
    c = k1 * e[E_UH] - k3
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
        codes[k] = ref_validate(e, agents, tol, x)
        if codes[k] != 0:
            continue
        ref_windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
        if one:
            out[k] = ref_contains_const1(e, tol, zones, t_in, t_out, x[0], x[1])
            continue
        if ref_active(zones, t_in, x[0], act) == 0:
            out[k] = False
            continue
        ok = ref_admissible(e, tol, zones, act, t_in, t_out, x[0], x[1], x[0], x[1], e[E_UL],
                         0.0, 1.0, kind, S, dt, lo, hi, fl)[0]
        out[k] = not ok


@njit(cache=True, parallel=True)
def _contains_par(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    n = states.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _contains_chunk(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out,
                        codes, c * CHUNK, min(n, (c + 1) * CHUNK))


def ref_contains_batch(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    args = (e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes)
    if states.shape[0] >= PARALLEL_MIN:
        _contains_par(*args)
    else:
        _contains_chunk(*args, 0, states.shape[0])
