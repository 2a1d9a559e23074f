"""The fast kernels of the plan families: the same decisions and sets as
``hmhs.supervisor.plans.reference``, bit for bit, with fewer closed-form evaluations."""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hmhs._jit import njit
from hmhs.kinematics import (
    state_after,
)
from hmhs.supervisor.plans.reference import (
    AH,
    AL,
    BH,
    BL,
    CHUNK,
    E_UH,
    E_UL,
    PARALLEL_MIN,
    SCAN,
    plan_time,
    ref_active,
    ref_after,
    ref_before,
    ref_check_est,
    ref_contains_const1,
    ref_plan_of,
    ref_plan_ok,
    ref_slack,
    ref_validate,
    ref_windows,
)

_INF = math.inf


# ----------------------------------------------------------------------------------------------
# fast kernels: the same decisions and sets, bit for bit, with fewer closed-form evaluations
# ----------------------------------------------------------------------------------------------
# The kernels above are the reference. The fast ones evaluate each zone's four
# constant-continuation predicates once (:func:`_fadmissible`) and differ in the switch-once
# search of a sub-family (:func:`ref_family_ok`): its per-zone bisections run lazily, all of them
# one step per round, and the search stops with "no plan" as soon as the gaps the brackets
# already guarantee cover every plan but the two constant continuations. Every bisection makes
# the reference's probes (the same closed forms on the same arguments) in the reference's
# order, so when it is finished its result is the reference's; and "no plan" is returned only
# where the reference's candidate test rejects every candidate. tests/test_plans_kernels.py
# checks the two paths for equality.


@njit(cache=True, inline="always")
def _fstep(e, after, x, p, v, c0, t0, d0, v1, tc, m, atol, rtol, fam, S, dt, good, bad):
    """One step of the bisection of :func:`ref_family_ok` for one zone (``after``: the bracket
    ``good < bad`` of ``alpha``, else ``bad < good`` of ``beta``): the reference's probe at
    ``(good + bad) // 2``. Returns the new ``(good, bad)``."""
    mid = (good + bad) // 2
    u1, t1, u2 = ref_plan_of(e, fam, mid, S, dt)
    if after:
        ok = ref_after(e, x, p, v, c0, t0, d0, v1, u1, t1, u2, tc, m, atol, rtol)
    else:
        ok = ref_before(e, x, p, v, c0, t0, d0, v1, u1, t1, u2, tc, m, atol, rtol)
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
    """:func:`ref_family_ok` with lazy bisections (section comment above): rounds of one step of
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
        part[z] = act[z] and not (fl[z] & AH or fl[z] & BL)
        if not part[z]:
            continue
        n_part += 1
        # brackets; no AFTER flag: alpha = -1 exactly; no BEFORE flag: beta = top + 1 exactly
        if fl[z] & AL:
            brk[z, 0], brk[z, 1] = 0, top
        else:
            brk[z, 0], brk[z, 1] = -1, 0
        if fl[z] & BH:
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
            u1, t1, u2 = ref_plan_of(e, fam, j, S, dt)
            if ref_plan_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                        v1b, u1, t1, u2, m, 0):
                return j
    return -1


@njit(cache=True)
def _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u0, t0, m, kind, S, dt,
                 lo, hi, fl, part, brk):
    """:func:`ref_admissible` with the lazy sub-family search :func:`_ffamily_ok`, and the
    constant-continuation predicates evaluated once for both the common-case checks and the
    flags (the same predicates in the same order)."""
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
            r = ref_after(e, zones[z, 0], pa, va, c0, t0, d0a, v1a, u1, 0.0, u2, t_out[z], m, atol,
                       rtol)
            brk[z, 2 * tail] = 1 if r else 0
            if r:
                continue
            r = ref_before(e, zones[z, 1], pb, vb, c0, t0, d0b, v1b, u1, 0.0, u2, t_in[z], m, atol,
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
            brk[z, 0] = 1 if ref_after(e, zl, pa, va, c0, t0, d0a, v1a, uh, 0.0, ul, t_out[z], m,
                                    atol, rtol) else 0
        if brk[z, 0] == 1:
            f |= AL
        if brk[z, 3] < 0:
            brk[z, 3] = 1 if ref_before(e, zh, pb, vb, c0, t0, d0b, v1b, ul, 0.0, uh, t_in[z], m,
                                     atol, rtol) else 0
        if brk[z, 3] == 1:
            f |= BH
        if f == 0:
            return False, -1, -1
        if brk[z, 1] < 0:
            brk[z, 1] = 1 if ref_before(e, zh, pb, vb, c0, t0, d0b, v1b, uh, 0.0, ul, t_in[z], m,
                                     atol, rtol) else 0
        if brk[z, 1] == 1:
            f |= BL
        if brk[z, 2] < 0:
            brk[z, 2] = 1 if ref_after(e, zl, pa, va, c0, t0, d0a, v1a, ul, 0.0, uh, t_out[z], m,
                                    atol, rtol) else 0
        if brk[z, 2] == 1:
            f |= AH
        fl[z] = f
    for fam in range(2):
        j = _ffamily_ok(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, c0, t0, d0a, v1a, d0b,
                        v1b, m, fam, S, dt, lo, hi, fl, part, brk)
        if j >= 0:
            return True, fam, j
    return False, -1, -1


@njit(cache=True)
def fast_work(nz):
    """Scratch of the fast kernels: ``(part, brk)`` of :func:`_ffamily_ok`."""
    return np.empty(nz, dtype=np.bool_), np.empty((nz, 4), dtype=np.int64)


@njit(cache=True)
def _fbisect(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, dt, kind, S, lo, hi, fl, good,
             bad, ud, below, res, fam, j, part, brk):
    """:func:`ref_bisect` on :func:`_fadmissible`."""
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
def fast_decide_core(e, tol, zones, t_in, t_out, pb, vb, pa, va, ud, dt, kind, S, res, act, lo, hi,
                  fl, part, brk):
    """:func:`ref_decide_core` on the fast kernels (identical decisions)."""
    n_act = ref_active(zones, t_in, pb, act)
    if n_act == 0:
        return ud, False
    if _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ud, dt, 2.0, kind, S, dt,
                    lo, hi, fl, part, brk)[0]:
        return ud, False
    ul, uh = e[E_UL], e[E_UH]
    has_low, fam_l, j_l = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, ul, dt,
                                       2.0, kind, S, dt, lo, hi, fl, part, brk)
    has_high, fam_h, j_h = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, uh, dt,
                                        2.0, kind, S, dt, lo, hi, fl, part, brk)
    g_l, b_l, g_h, b_h = ul, uh, uh, ul
    if n_act >= 2 and (has_low or has_high):
        step = (uh - ul) / SCAN
        hit_l = False
        hit_h = False
        k = 1
        while not (hit_l or hit_h) and k <= SCAN:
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
def fast_margin(e, tol, zones, t_in, t_out, pb, vb, pa, va, u, dt, kind, S, act, lo, hi, fl, part,
             brk):
    """:func:`ref_margin` on the fast kernels."""
    if ref_active(zones, t_in, pb, act) == 0:
        return _INF
    ul, uh = e[E_UL], e[E_UH]
    best = max(ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, uh, 0.0, ul),
               ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, ul, 0.0, uh))
    ok, fam, j = _fadmissible(e, tol, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, 2.0, kind,
                              S, dt, lo, hi, fl, part, brk)
    if ok:
        u1, t1, u2 = ref_plan_of(e, fam, j, S, dt)
        best = max(best, ref_slack(e, zones, act, t_in, t_out, pb, vb, pa, va, u, dt, u1, t1, u2))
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
    part, brk = fast_work(nz)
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
        uu, oo = fast_decide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], u, dt, kind, S,
                               res, act, lo, hi, fl, part, brk)
        out_u[k] = uu
        out_o[k] = oo


@njit(cache=True, parallel=True)
def _fdecide_batch_par(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                       S, res, out_u, out_o, codes):
    n = states.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _fdecide_chunk(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind,
                       S, res, out_u, out_o, codes, c * CHUNK, min(n, (c + 1) * CHUNK))


def fast_decide_batch(e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S,
                   res, out_u, out_o, codes):
    args = (e, agents, tol, zone_agent, zones, acc, acc_n, est, states, ud, dt, kind, S, res,
            out_u, out_o, codes)
    if states.shape[0] >= PARALLEL_MIN:
        _fdecide_batch_par(*args)
    else:
        _fdecide_chunk(*args, 0, states.shape[0])


@njit(cache=True)
def fast_decide_windows_batch(e, tol, zones, t_in, t_out, eb, ea, ud, dt, kind, S, res, out_u,
                           out_o, out_m, margin):
    nz = zones.shape[0]
    act = np.empty(nz, dtype=np.bool_)
    lo = np.empty(nz, dtype=np.int64)
    hi = np.empty(nz, dtype=np.int64)
    fl = np.empty(nz, dtype=np.int64)
    part, brk = fast_work(nz)
    for k in range(ud.shape[0]):
        u, o = fast_decide_core(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                             ea[k, 1], ud[k], dt, kind, S, res, act, lo, hi, fl, part, brk)
        out_u[k] = u
        out_o[k] = o
        if margin:
            out_m[k] = fast_margin(e, tol, zones, t_in[k], t_out[k], eb[k, 0], eb[k, 1], ea[k, 0],
                                ea[k, 1], u, dt, kind, S, act, lo, hi, fl, part, brk)


@njit(cache=True)
def fast_decide_one(e, agents, tol, zone_agent, zones, acc, est, x, ud, dt, kind, S, res, t_in,
                 t_out, act, lo, hi, fl, part, brk):
    code = ref_validate(e, agents, tol, x)
    if code != 0:
        return math.nan, False, code
    if not (ud >= e[E_UL] and ud <= e[E_UH]):
        return math.nan, False, 999
    ref_windows(agents, zone_agent, zones, acc, est, x, t_in, t_out)
    u, o = fast_decide_core(e, tol, zones, t_in, t_out, x[0], x[1], x[0], x[1], ud, dt, kind, S, res,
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
    part, brk = fast_work(nz)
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
        ok = _fadmissible(e, tol, zones, act, t_in, t_out, x[0], x[1], x[0], x[1], e[E_UL], 0.0,
                          1.0, kind, S, dt, lo, hi, fl, part, brk)[0]
        out[k] = not ok


@njit(cache=True, parallel=True)
def _fcontains_par(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    n = states.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _fcontains_chunk(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out,
                         codes, c * CHUNK, min(n, (c + 1) * CHUNK))


def fast_contains_batch(e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes):
    args = (e, agents, tol, zone_agent, zones, acc, est, states, kind, S, dt, out, codes)
    if states.shape[0] >= PARALLEL_MIN:
        _fcontains_par(*args)
    else:
        _fcontains_chunk(*args, 0, states.shape[0])
