"""Tests of hmhs.pre.order: exact single-agent motion, Pre_u and Prop. 15 for the intersection.

Cross-checks are independent of the closed forms under test: scipy ``solve_ivp`` (DOP853 with
saturation events) for the single-agent motion, and a dense brute-force simulation of both
vehicles (vehicle 2 under many acceleration signals) for ``Pre_u`` and ``Pre_L ∩ Pre_H``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hmhs import tolerances
from hmhs.capture import capture_sets
from hmhs.errors import ModelError, SetError, StateError
from hmhs.estimator import Estimator
from hmhs.model import HiddenModeSystem
from hmhs.pre import (
    LongitudinalDynamics,
    OrderCaptureSet,
    OrderPreSet,
    TwoAgentGame,
    advance,
    occupancy_window,
    order_pre,
    order_pre_operator,
)
from hmhs.pre import order as order_mod
from hmhs.sets import Box

# defaults of the intersection application (Sec. VIII; k's and speed bounds: documented choices)
L, U = 500.0, 550.0
DBAR, BETA = 0.4, {"a": 0.6, "c": 0.0, "b": -0.6}
V1 = LongitudinalDynamics(vmin=2.0, vmax=30.0, k1=1.0, k2=1e-4, k3=0.0)
V2 = LongitudinalDynamics(vmin=2.0, vmax=30.0)
GAME = TwoAgentGame(V1, -1.0, 1.0, (L, U), V2, (L, U))


def accel_of(modes: frozenset[str]) -> tuple[float, float]:
    return (min(BETA[q] for q in modes) - DBAR, max(BETA[q] for q in modes) + DBAR)


# ----------------------------------------------------------------------------------------------
# independent reference: solve_ivp with saturation events
# ----------------------------------------------------------------------------------------------


class RefTrajectory:
    """Saturated longitudinal motion under a constant input, integrated by DOP853."""

    def __init__(self, dyn: LongitudinalDynamics, u: float, p0: float, v0: float, horizon: float):
        c = dyn.k1 * u - dyn.k3
        self.p0, self.v0, self.horizon = p0, v0, horizon
        g0 = c - dyn.k2 * v0 * v0
        self.const = g0 == 0 or (v0 >= dyn.vmax and g0 > 0) or (v0 <= dyn.vmin and g0 < 0)
        self.t_sat = math.inf
        if self.const:
            self.v_sat = v0
            return

        def rhs(t, y):
            return [y[1], c - dyn.k2 * y[1] ** 2]

        def hit_max(t, y):
            return y[1] - dyn.vmax

        def hit_min(t, y):
            return y[1] - dyn.vmin

        hit_max.terminal, hit_max.direction = True, 1
        hit_min.terminal, hit_min.direction = True, -1
        sol = solve_ivp(rhs, (0.0, horizon), [p0, v0], method="DOP853", rtol=1e-13, atol=1e-11,
                        events=[hit_max, hit_min], dense_output=True)
        self.sol = sol
        if sol.status == 1:  # a bound was hit: constant speed afterwards
            self.t_sat = float(sol.t[-1])
            self.p_sat = float(sol.y[0, -1])
            self.v_sat = dyn.vmax if sol.t_events[0].size else dyn.vmin

    def __call__(self, t: float) -> tuple[float, float]:
        if self.const:
            return self.p0 + self.v0 * t, self.v0
        if t >= self.t_sat:
            return self.p_sat + self.v_sat * (t - self.t_sat), self.v_sat
        y = self.sol.sol(t)
        return float(y[0]), float(y[1])

    def time_to(self, x: float) -> float:
        if x <= self.p0:
            return 0.0
        return brentq(lambda t: self(t)[0] - x, 0.0, self.horizon, xtol=1e-13, rtol=1e-14)


def random_dynamics(rng: np.random.Generator, drag: bool) -> LongitudinalDynamics:
    vmin = rng.uniform(0.5, 5.0)
    return LongitudinalDynamics(
        vmin=vmin, vmax=vmin + rng.uniform(5.0, 40.0), k1=rng.uniform(0.5, 2.0),
        k2=rng.uniform(1e-4, 5e-3) if drag else 0.0, k3=rng.uniform(-0.2, 0.3),
    )


def motion_cases(n: int, seed: int):
    """(dyn, u, v0) covering k2 = 0 / > 0, c >, =, < 0, terminal speed in/out, speeds at bounds."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        dyn = random_dynamics(rng, drag=i % 2 == 1)
        kind = i % 5
        if kind == 0:  # c = 0 exactly
            u = dyn.k3 / dyn.k1
        elif kind == 1 and dyn.k2 > 0:  # terminal speed inside the bounds
            vt = rng.uniform(dyn.vmin, dyn.vmax)
            u = (dyn.k2 * vt * vt + dyn.k3) / dyn.k1
        else:
            u = rng.uniform(-2.0, 2.0)
        v0 = [dyn.vmin, dyn.vmax, rng.uniform(dyn.vmin, dyn.vmax)][i % 3]
        cases.append((dyn, u, v0))
    return cases


@pytest.mark.parametrize("seed", [0, 1])
def test_advance_matches_solve_ivp(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    for dyn, u, v0 in motion_cases(40, seed):
        p0 = rng.uniform(-100.0, 100.0)
        times = np.array([0.0, 0.01, 0.5, 3.0, 17.0, 60.0])
        ref = RefTrajectory(dyn, u, p0, v0, horizon=70.0)
        p, v = advance(dyn, p0, v0, u, times)
        for t, pi, vi in zip(times, p, v, strict=True):
            rp, rv = ref(t)
            assert pi == pytest.approx(rp, rel=1e-7, abs=1e-7), (dyn, u, v0, t)
            assert vi == pytest.approx(rv, rel=1e-7, abs=1e-7), (dyn, u, v0, t)
            assert dyn.vmin <= vi <= dyn.vmax


@pytest.mark.parametrize("seed", [0, 1])
def test_occupancy_window_matches_solve_ivp(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    for dyn, u, v0 in motion_cases(40, seed + 7):
        p0 = rng.uniform(-50.0, 50.0)
        lo = p0 + rng.uniform(-20.0, 150.0)
        hi = lo + rng.uniform(0.5, 100.0)
        t_in, t_out = occupancy_window(dyn, p0, v0, u, lo, hi)
        if p0 > hi:
            assert (float(t_in), float(t_out)) == (math.inf, -math.inf)
            continue
        horizon = (hi - p0) / dyn.vmin + 1.0
        ref = RefTrajectory(dyn, u, p0, v0, horizon)
        assert float(t_in) == pytest.approx(ref.time_to(lo), rel=1e-7, abs=1e-7)
        assert float(t_out) == pytest.approx(ref.time_to(hi), rel=1e-7, abs=1e-7)
        assert (float(t_in) == 0.0) == (p0 >= lo)


def test_advance_is_a_flow() -> None:
    """advance(t1 + t2) = advance(t2) ∘ advance(t1) (semigroup property), vectorised."""
    rng = np.random.default_rng(3)
    for dyn, u, v0 in motion_cases(30, 11):
        t1, t2 = rng.uniform(0, 20, size=2)
        p_a, v_a = advance(dyn, 0.0, v0, u, t1 + t2)
        p_m, v_m = advance(dyn, 0.0, v0, u, t1)
        p_b, v_b = advance(dyn, p_m, v_m, u, t2)
        assert float(p_b) == pytest.approx(float(p_a), rel=1e-9, abs=1e-9)
        assert float(v_b) == pytest.approx(float(v_a), rel=1e-9, abs=1e-9)


def test_time_bounds_bracket_the_exact_time() -> None:
    """The constant-acceleration bounds used to skip closed forms bracket the exact time."""
    rng = np.random.default_rng(4)
    for dyn, u, v0 in motion_cases(200, 21):
        c = dyn.k1 * u - dyn.k3
        for dp in rng.uniform(0.0, 400.0, 5):
            t = order_mod._time_to(c, dyn.k2, v0, dyn.vmin, dyn.vmax, dp)
            lo, hi = order_mod._time_bounds(c, dyn.k2, v0, dyn.vmin, dyn.vmax, dp)
            assert lo <= t * (1 + 1e-12) + 1e-12 and t <= hi * (1 + 1e-12) + 1e-12
            if dyn.k2 == 0:
                assert lo == hi == t


def test_advance_broadcasts_and_validates() -> None:
    p, v = advance(V1, np.zeros((3, 1)), np.array([2.0, 10.0]), 1.0, 0.5)
    assert p.shape == v.shape == (3, 2)
    with pytest.raises(StateError, match="^v: speed"):
        advance(V1, 0.0, 31.0, 0.0, 1.0)
    with pytest.raises(StateError, match="^dt: must be >= 0"):
        advance(V1, 0.0, 10.0, 0.0, -1.0)
    with pytest.raises(StateError, match="^p: must be finite"):
        advance(V1, np.nan, 10.0, 0.0, 1.0)
    with pytest.raises(StateError, match=r"^\(lo, hi\)"):
        occupancy_window(V1, 0.0, 10.0, 0.0, 5.0, 5.0)
    # a speed off a bound by rounding only is clipped onto it, not refused
    p, v = advance(V1, 0.0, 30.0 + 1e-13, 1.0, 1.0)
    assert float(v) == 30.0


# ----------------------------------------------------------------------------------------------
# model validation
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"vmin": 5.0, "vmax": 5.0}, "vmax"),
        ({"vmin": -0.5, "vmax": 5.0}, "vmin"),
        ({"vmin": -1.0, "vmax": 5.0}, "vmin"),
        ({"vmin": 1.0, "vmax": 5.0, "k1": 0.0}, "k1"),
        ({"vmin": 1.0, "vmax": 5.0, "k2": -1e-3}, "k2"),
        ({"vmin": 1.0, "vmax": float("nan")}, "vmax"),
        ({"vmin": 1.0, "vmax": 5.0, "k3": float("inf")}, "k3"),
    ],
)
def test_dynamics_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(ModelError, match=f"^{field}: "):
        LongitudinalDynamics(**kwargs)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"u_low": 1.0, "u_high": -1.0}, "u_high"),
        ({"conflict1": (550.0, 500.0)}, "conflict1"),
        ({"conflict2": (500.0, float("nan"))}, r"conflict2\[1\]"),
        ({"conflict2": (500.0,)}, "conflict2"),
        ({"u_low": float("nan")}, "u_low"),
    ],
)
def test_game_validation(change: dict, field: str) -> None:
    kw = {"agent1": V1, "u_low": -1.0, "u_high": 1.0, "conflict1": (L, U), "agent2": V2,
          "conflict2": (L, U)} | change
    with pytest.raises(ModelError, match=f"^{field}: "):
        TwoAgentGame(**kw)


def test_pre_set_validation() -> None:
    with pytest.raises(ModelError, match="^accel: must satisfy"):
        OrderPreSet(GAME, 0.0, (1.0, -1.0))
    with pytest.raises(ModelError, match="^u: must lie"):
        OrderPreSet(GAME, 2.0, (-1.0, 1.0))
    pre = order_pre(GAME, -1.0, 1.0)
    with pytest.raises(StateError, match=r"^states\[\.\.\., 3\]: speed"):
        pre.contains([400.0, 10.0, 400.0, 1.0])
    with pytest.raises(StateError, match=r"^states\[\.\.\., 0\]: must be finite"):
        pre.contains([np.nan, 10.0, 400.0, 10.0])
    with pytest.raises(StateError, match="^states: must have shape"):
        pre.contains([1.0, 2.0, 3.0])


def test_unsafe_box_and_tolerance_policy() -> None:
    bad = GAME.unsafe
    assert isinstance(bad, Box)
    assert bad.equals(Box([L, -np.inf, L, -np.inf], [U, np.inf, U, np.inf]))
    # the numba guard is the policy's guard
    for t in (0.0, 1.0, 1e3, 1e7):
        assert order_mod._guard(t, tolerances.TIME_ATOL, tolerances.REL_TOL) == tolerances.guard(t)


# ----------------------------------------------------------------------------------------------
# brute force: both vehicles simulated densely (independent of the closed forms)
# ----------------------------------------------------------------------------------------------

SIM_DT = 1e-2
HORIZON_STEPS = 9_000  # 90 s: vehicle 1 (start >= 380, speed >= 2) has left [L1, U1] by then


@njit(cache=False)  # test-local kernels: no on-disk cache (parallel runs)
def _rk4_vehicle1(k1, k2, k3, vmin, vmax, u, u_late, switch, p0, v0, n_steps, dt):
    out = np.empty((n_steps + 1, p0.size))
    p, v = p0.copy(), v0.copy()
    out[0] = p
    for k in range(n_steps):
        for i in range(p.size):
            uu = u[i] if k * dt < switch[i] else u_late[i]
            vi = v[i]
            s_v = 0.0
            s_a = 0.0
            a_prev = 0.0
            for j in range(4):
                if j == 0:
                    vj = vi
                elif j < 3:
                    vj = min(max(vi + 0.5 * dt * a_prev, vmin), vmax)
                else:
                    vj = min(max(vi + dt * a_prev, vmin), vmax)
                a = k1 * uu - k2 * vj * vj - k3
                if (vj >= vmax and a > 0) or (vj <= vmin and a < 0):
                    a = 0.0
                w = 1.0 if j == 0 or j == 3 else 2.0
                s_v += w * vj
                s_a += w * a
                a_prev = a
            p[i] += dt / 6 * s_v
            v[i] = min(max(vi + dt / 6 * s_a, vmin), vmax)
        out[k + 1] = p
    return out


def sim_vehicle1(dyn: LongitudinalDynamics, u: np.ndarray, p: np.ndarray, v: np.ndarray,
                 n_steps: int = HORIZON_STEPS, dt: float = SIM_DT,
                 u_late: np.ndarray | None = None, switch: np.ndarray | None = None) -> np.ndarray:
    """RK4 of the saturated vehicle-1 dynamics; optional switch of the input at time ``switch``.

    Returns positions at the sample times ``k dt``, shape (n_steps + 1, N).
    """
    u = np.asarray(u, dtype=float)
    u_late = u if u_late is None else np.asarray(u_late, dtype=float)
    switch = np.full(u.size, np.inf) if switch is None else np.asarray(switch, dtype=float)
    return _rk4_vehicle1(dyn.k1, dyn.k2, dyn.k3, dyn.vmin, dyn.vmax, u, u_late, switch,
                         np.asarray(p, dtype=float), np.asarray(v, dtype=float), n_steps, dt)


def kin(p: float, v: float, a: float, t: float, vmin: float, vmax: float) -> tuple[float, float]:
    """Exact state of ``p̈ = a`` (k2 = 0) with speed saturation after time ``t`` (scalar)."""
    if t <= 0:
        return p, v
    t_hit = (vmax - v) / a if a > 0 else (vmin - v) / a if a < 0 else math.inf
    t_acc = min(max(t_hit, 0.0), t)
    v_mid = v + a * t_acc
    return p + v * t_acc + 0.5 * a * t_acc**2 + v_mid * (t - t_acc), v_mid


@njit(cache=False)  # test-local kernels: no on-disk cache (parallel runs)
def _kin_signal(p0, v0, accel, vmin, vmax, dt):
    out = np.empty((accel.shape[0] + 1, p0.size))
    p, v = p0.copy(), v0.copy()
    out[0] = p
    for k in range(accel.shape[0]):
        for i in range(p.size):
            a = accel[k, i]
            t_hit = (vmax - v[i]) / a if a > 0 else (vmin - v[i]) / a if a < 0 else np.inf
            t_acc = min(max(t_hit, 0.0), dt)
            v_mid = v[i] + a * t_acc
            p[i] += v[i] * t_acc + 0.5 * a * t_acc * t_acc + v_mid * (dt - t_acc)
            v[i] = v_mid
        out[k + 1] = p
    return out


def sim_vehicle2(p: np.ndarray, v: np.ndarray, accel: np.ndarray, vmin: float, vmax: float,
                 dt: float = SIM_DT) -> np.ndarray:
    """``kin`` over a piecewise-constant signal ``accel`` (n_steps, N), at every state.

    Returns positions at the sample times, shape (n_steps + 1, N).
    """
    return _kin_signal(np.asarray(p, dtype=float), np.asarray(v, dtype=float),
                       np.ascontiguousarray(accel, dtype=float), vmin, vmax, dt)


def signals(kind: str, rng: np.random.Generator, n: int, lo: float, hi: float,
            n_steps: int = HORIZON_STEPS) -> np.ndarray:
    """Vehicle-2 acceleration signals (n_steps, n) with values in [lo, hi]."""
    t = np.arange(n_steps)[:, None] * SIM_DT
    span = n_steps * SIM_DT
    if kind == "low":
        return np.full((n_steps, n), lo)
    if kind == "high":
        return np.full((n_steps, n), hi)
    if kind in ("hl", "lh"):  # bang-bang with one random switch
        s = rng.uniform(0, span / 2, size=n)
        first, second = (hi, lo) if kind == "hl" else (lo, hi)
        return np.where(t < s, first, second)
    if kind == "hlh":  # two switches
        s1 = rng.uniform(0, span / 3, size=n)
        s2 = s1 + rng.uniform(0, span / 3, size=n)
        return np.where(t < s1, hi, np.where(t < s2, lo, hi))
    # random piecewise constant, pieces of 0.5 s
    pieces = rng.uniform(lo, hi, size=(n_steps // 50 + 1, n))
    return pieces[np.arange(n_steps) // 50]


def collides(p1: np.ndarray, p2: np.ndarray, game: TwoAgentGame) -> np.ndarray:
    (l1, u1), (l2, u2) = game.conflict1, game.conflict2
    return np.any((p1 >= l1) & (p1 <= u1) & (p2 >= l2) & (p2 <= u2), axis=0)


def near_boundary_states(pre, rng: np.random.Generator, n: int) -> np.ndarray:
    """States close to the boundary of ``pre`` along p2 (bisection, then perturbed by ±δ)."""
    out: list[np.ndarray] = []
    grid = np.linspace(300.0, 560.0, 53)
    while len(out) < n:
        x = np.array([rng.uniform(380, 520), rng.uniform(2, 30), 0.0, rng.uniform(2, 30)])
        pts = np.tile(x, (grid.size, 1))
        pts[:, 2] = grid
        m = pre.contains(pts)
        for j in np.flatnonzero(m[1:] != m[:-1]):
            a, b = grid[j], grid[j + 1]  # membership flips between a and b
            inside_at_b = bool(m[j + 1])
            for _ in range(60):
                mid = 0.5 * (a + b)
                x[2] = mid
                if bool(pre.contains(x)) == inside_at_b:
                    b = mid
                else:
                    a = mid
            for delta in (-2e-2, -2e-3, 2e-3, 2e-2):
                y = x.copy()
                y[2] = b + delta
                out.append(y)
    return np.array(out[:n])


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(380, 560, n), rng.uniform(2, 30, n),
                            rng.uniform(300, 560, n), rng.uniform(2, 30, n)])


def has_witness(x: np.ndarray, u: float, accel: tuple[float, float]) -> bool:
    """Reconstruct a colliding vehicle-2 signal (a_high until s, then a_low) from state x.

    Vehicle 1 by solve_ivp (``RefTrajectory``), vehicle 2 by exact kinematics (``kin``); the
    collision is verified by evaluating both at the found time.
    """
    ref = RefTrajectory(V1, u, x[0], x[1], horizon=120.0)
    if x[0] > U:
        return False
    t1_in, t1_out = ref.time_to(L), ref.time_to(U)

    def p2_at(s: float, t: float) -> float:
        p, v = kin(x[2], x[3], accel[1], min(s, t), V2.vmin, V2.vmax)
        return kin(p, v, accel[0], t - min(s, t), V2.vmin, V2.vmax)[0]

    for t_star in np.concatenate([[t1_in, t1_out], np.linspace(t1_in, t1_out, 41)]):
        lo_p, hi_p = p2_at(0.0, t_star), p2_at(math.inf, t_star)
        if hi_p < L or lo_p > U:
            continue
        target = min(max(0.5 * (L + U), lo_p), hi_p)
        s = 0.0 if lo_p >= target else brentq(
            lambda s, t=t_star, y=target: p2_at(s, t) - y, 0.0, t_star, xtol=1e-12
        )
        p1 = ref(t_star)[0]
        if L - 1e-7 <= p1 <= U + 1e-7 and L - 1e-7 <= p2_at(s, t_star) <= U + 1e-7:
            return True
    return False


def test_pre_u_matches_brute_force() -> None:
    """Every simulated collision starts in Pre_u; every state of Pre_u has a colliding witness."""
    rng = np.random.default_rng(50)
    accel = accel_of(frozenset("abc"))
    states, us, inside = [], [], []
    for u in (-1.0, 0.3, 1.0):
        pre = OrderPreSet(GAME, u, accel)
        x = np.concatenate([near_boundary_states(pre, rng, 80), random_states(rng, 80)])
        states.append(x)
        us.append(np.full(len(x), u))
        inside.append(pre.contains(x))
    states, us, inside = np.concatenate(states), np.concatenate(us), np.concatenate(inside)
    assert 0.2 < inside.mean() < 0.8  # both sides are exercised
    p1 = sim_vehicle1(V1, us, states[:, 0], states[:, 1])
    # soundness: collisions found under many signals only start from states in Pre_u
    hits = np.zeros(len(states), dtype=bool)
    for kind in ("low", "high", "hl", "lh", "hlh", "random"):
        for _ in range(1 if kind in ("low", "high") else 3):
            acc = signals(kind, rng, len(states), *accel)
            p2 = sim_vehicle2(states[:, 2], states[:, 3], acc, V2.vmin, V2.vmax)
            hit = collides(p1, p2, GAME)
            assert not np.any(hit & ~inside), (kind, states[hit & ~inside][:3])
            hits |= hit
    assert hits.sum() > 0.5 * inside.sum()  # the signals do find collisions
    # completeness: every state of Pre_u has a witness signal
    for x, u in zip(states[inside], us[inside], strict=True):
        assert has_witness(x, u, accel), (x, u)


def test_capture_set_equals_intersection_and_is_monotone() -> None:
    rng = np.random.default_rng(7)
    states = random_states(rng, 20_000)
    for modes in (frozenset("abc"), frozenset("bc"), frozenset("b")):
        lo, hi = accel_of(modes)
        cap = order_pre(GAME, lo, hi)
        assert isinstance(cap, OrderCaptureSet)
        both = cap.pre_low.contains(states) & cap.pre_high.contains(states)
        assert np.array_equal(cap.contains(states), both)
    # Prop. 5 (iv): a wider acceleration interval gives a superset (strictly, for these states)
    prev = None
    for lo, hi in [(-0.2, 0.2), (-0.6, 0.4), (-1.0, 1.0), (-2.0, 1.5)]:
        cur = {u: OrderPreSet(GAME, u, (lo, hi)).contains(states) for u in (-1.0, 0.0, 1.0)}
        if prev is not None:
            for u in cur:
                assert np.all(cur[u] >= prev[u]) and cur[u].sum() > prev[u].sum()
        prev = cur
    # Bad ⊆ Pre (Prop. 5 (i)) and the inclusion decided exactly for nested intervals
    bad_states = np.column_stack([rng.uniform(L, U, 500), rng.uniform(2, 30, 500),
                                  rng.uniform(L, U, 500), rng.uniform(2, 30, 500)])
    small, big = order_pre(GAME, -0.2, 0.2), order_pre(GAME, -1.0, 1.0)
    assert small.contains(bad_states).all()
    assert small.is_subset(big) and small.equals(order_pre(GAME, -0.2, 0.2))
    assert not small.is_empty()


def test_boundary_states_are_captured() -> None:
    """Closed set: vehicle 1 leaving exactly when vehicle 2 can arrive is captured."""
    cap = order_pre(GAME, -1.0, 1.0)
    # vehicle 2 at L2 (tA = 0), vehicle 1 exactly at U1 (t1_out = 0): touching windows
    assert cap.contains(np.array([U, 10.0, L, 10.0]))
    assert not cap.contains(np.array([U + 1e-6, 10.0, L, 10.0]))
    # vehicle 2 exactly at U2 can still be inside at t = 0
    assert cap.contains(np.array([L, 10.0, U, 10.0]))
    # touching in time: vehicle 1 (constant speed 30 at vmax) leaves U1 exactly when vehicle 2
    # (constant speed 30 at vmax under a_high) reaches L2
    x = np.array([U - 30.0, 30.0, L - 30.0, 30.0])
    assert cap.contains(x)
    assert not cap.contains(x - np.array([0.0, 0.0, 1e-6, 0.0]))


def test_outside_capture_set_is_escaped_by_a_constant_input() -> None:
    """x ∉ Pre_L ∩ Pre_H ⇒ u_L or u_H constant avoids Bad against every simulated signal."""
    rng = np.random.default_rng(11)
    accel = accel_of(frozenset("abc"))
    cap = order_pre(GAME, *accel)
    states = np.concatenate([near_boundary_states(cap, rng, 60), random_states(rng, 60)])
    out = states[~cap.contains(states)]
    assert len(out) > 30
    use_low = ~cap.pre_low.contains(out)
    u = np.where(use_low, GAME.u_low, GAME.u_high)
    p1 = sim_vehicle1(V1, u, out[:, 0], out[:, 1])
    for kind in ("low", "high", "hl", "lh", "hlh", "random"):
        acc = signals(kind, rng, len(out), *accel)
        p2 = sim_vehicle2(out[:, 2], out[:, 3], acc, V2.vmin, V2.vmax)
        assert not collides(p1, p2, GAME).any(), kind


def test_inside_capture_set_no_switching_policy_escapes() -> None:
    """Prop. 15 (⊆ direction) against open-loop vehicle-1 policies switching u_L ↔ u_H.

    For states in Pre_L ∩ Pre_H and a random switch time, vehicle 1's occupancy window under the
    switching input (simulated) must meet vehicle 2's window [tA, tB] (simulated extremes),
    i.e. some vehicle-2 signal collides.
    """
    rng = np.random.default_rng(13)
    accel = accel_of(frozenset("abc"))
    cap = order_pre(GAME, *accel)
    states = random_states(rng, 3000)
    states = states[cap.contains(states) & (states[:, 0] < L) & (states[:, 2] < L)][:60]
    assert len(states) >= 40
    n = len(states)
    t = np.arange(HORIZON_STEPS + 1) * SIM_DT
    p2_hi = sim_vehicle2(states[:, 2], states[:, 3], signals("high", rng, n, *accel),
                         V2.vmin, V2.vmax)
    p2_lo = sim_vehicle2(states[:, 2], states[:, 3], signals("low", rng, n, *accel),
                         V2.vmin, V2.vmax)
    t_a = np.array([t[np.argmax(p2_hi[:, i] >= L)] for i in range(n)])
    t_b = np.array([t[np.flatnonzero(p2_lo[:, i] <= U)[-1]] for i in range(n)])
    for first, second in ((-1.0, 1.0), (1.0, -1.0)):
        switch = rng.uniform(0, 30, size=n)
        p1 = sim_vehicle1(V1, np.full(n, first), states[:, 0], states[:, 1],
                          u_late=np.full(n, second), switch=switch)
        for i in range(n):
            in1 = (p1[:, i] >= L) & (p1[:, i] <= U)
            e, f = t[in1][0], t[in1][-1]
            assert max(e, t_a[i]) <= min(f, t_b[i]) + 2 * SIM_DT, (states[i], switch[i])


# ----------------------------------------------------------------------------------------------
# the pre operator for hmhs.capture (Lemma 1)
# ----------------------------------------------------------------------------------------------


def test_order_pre_operator_with_lemma1() -> None:
    def field(q: str):
        def f(x, u, d):
            return np.stack([x[..., 1], u[..., 0], x[..., 3], BETA[q] + d[..., 0]], axis=-1)
        return f

    system = HiddenModeSystem(
        ["a", "c", "b"], ["sigma"], {("a", "sigma"): "c", ("c", "sigma"): "b"},
        {q: field(q) for q in "acb"}, 4, Box([-1.0], [1.0]), Box([-DBAR], [DBAR]), GAME.unsafe,
    )
    est = Estimator(
        [{"a", "b", "c"}, {"b", "c"}, {"b"}], ["y_cb", "y_b"],
        {(frozenset("abc"), "y_cb"): frozenset("bc"), (frozenset("abc"), "y_b"): frozenset("b"),
         (frozenset("bc"), "y_b"): frozenset("b")},
        initial={"a", "b", "c"}, system=system,
    )
    pre = order_pre_operator(GAME, accel_of)
    res = capture_sets(est, GAME.unsafe, pre, method="lemma1", system=system)
    rng = np.random.default_rng(5)
    states = random_states(rng, 5000)
    m1, m2, m3 = (res[frozenset(k)].contains(states) for k in ("abc", "bc", "b"))
    # Ĉ shrinks along the estimator's transitions (Prop. 5 (iv)), strictly for these bounds
    assert np.all(m2 <= m1) and np.all(m3 <= m2) and m3.sum() < m2.sum() < m1.sum()
    assert np.array_equal(m2, order_pre(GAME, *accel_of(frozenset("bc"))).contains(states))
    with pytest.raises(SetError, match="^target: order_pre_operator is exact only"):
        pre(frozenset("abc"), Box([0, 0, 0, 0], [1, 1, 1, 1]))
