"""Tests of hmhs.supervisor.order: the sampled-time least-restrictive supervisor (eq. (3)-(4)).

The closed loop is simulated here with the exact flow ``advance`` at a fine sub-step inside every
supervisor step, against random, bang-bang and adversarial vehicle-2 accelerations that respect
the bounds of the current estimate (estimates only shrink, Def. 10 (ii)).
"""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.errors import EstimatorError, ModelError, StateError
from hmhs.pre import LongitudinalDynamics, TwoAgentGame, advance, occupancy_window
from hmhs.supervisor import OrderSupervisor, SupervisorDecision

L, U = 500.0, 550.0
DBAR, BETA = 0.4, {"a": 0.6, "c": 0.0, "b": -0.6}
V1 = LongitudinalDynamics(vmin=2.0, vmax=30.0, k1=1.0, k2=1e-4, k3=0.0)
V2 = LongitudinalDynamics(vmin=2.0, vmax=30.0)
GAME = TwoAgentGame(V1, -1.0, 1.0, (L, U), V2, (L, U))
ESTIMATES = (frozenset("abc"), frozenset("bc"), frozenset("b"))


def accel_of(modes: frozenset[str]) -> tuple[float, float]:
    return (min(BETA[q] for q in modes) - DBAR, max(BETA[q] for q in modes) + DBAR)


BOUNDS = {e: accel_of(e) for e in ESTIMATES}


def supervisor(dt: float = 0.1) -> OrderSupervisor:
    return OrderSupervisor(GAME, BOUNDS, dt)


def random_states(rng: np.random.Generator, n: int, p1=(250, 520), p2=(250, 520)) -> np.ndarray:
    return np.column_stack([rng.uniform(*p1, n), rng.uniform(2, 30, n),
                            rng.uniform(*p2, n), rng.uniform(2, 30, n)])


def near_boundary(cap, rng: np.random.Generator, n: int,
                  deltas=(-1.0, -0.1, -1e-2, 1e-3, 1e-2, 0.1, 1.0)) -> np.ndarray:
    """States near the boundary of ``cap`` along p2 (bisection), shifted by ``deltas``."""
    out: list[np.ndarray] = []
    grid = np.linspace(300.0, 560.0, 53)
    while len(out) < n:
        x = np.array([rng.uniform(380, 520), rng.uniform(2, 30), 0.0, rng.uniform(2, 30)])
        pts = np.tile(x, (grid.size, 1))
        pts[:, 2] = grid
        m = cap.contains(pts)
        for j in np.flatnonzero(m[1:] != m[:-1]):
            a, b = grid[j], grid[j + 1]
            for _ in range(60):
                x[2] = 0.5 * (a + b)
                if bool(cap.contains(x)) == bool(m[j + 1]):
                    b = x[2]
                else:
                    a = x[2]
            for delta in deltas:
                y = x.copy()
                y[2] = b + delta
                out.append(y)
    return np.array(out[:n])


# ----------------------------------------------------------------------------------------------
# input validation
# ----------------------------------------------------------------------------------------------


def test_bad_input() -> None:
    for dt, field in ((0.0, "dt"), (-0.1, "dt"), (float("nan"), "dt")):
        with pytest.raises(ModelError, match=f"^{field}: "):
            OrderSupervisor(GAME, BOUNDS, dt)
    with pytest.raises(ModelError, match=r"^accel_bounds\[a,b,c\]: must satisfy"):
        OrderSupervisor(GAME, {frozenset("abc"): (1.0, -1.0)}, 0.1)
    with pytest.raises(ModelError, match=r"^accel_bounds\[b\]\[0\]: must be finite"):
        OrderSupervisor(GAME, {frozenset("b"): (float("nan"), 0.0)}, 0.1)
    with pytest.raises(ModelError, match="^accel_bounds: must be a non-empty"):
        OrderSupervisor(GAME, {}, 0.1)
    sup = supervisor()
    x = [400.0, 10.0, 400.0, 10.0]
    with pytest.raises(EstimatorError, match="^estimate: "):
        sup.decide(frozenset("a"), x, 0.0)
    with pytest.raises(StateError, match=r"^state\[1\]: speed"):
        sup.decide(ESTIMATES[0], [400.0, 40.0, 400.0, 10.0], 0.0)
    with pytest.raises(StateError, match=r"^state\[2\]: must be finite"):
        sup.decide(ESTIMATES[0], [400.0, 10.0, np.nan, 10.0], 0.0)
    with pytest.raises(StateError, match="^u_desired: "):
        sup.decide(ESTIMATES[0], x, 1.5)
    with pytest.raises(StateError, match="^u_desired: "):
        sup.decide(ESTIMATES[0], x, np.nan)
    with pytest.raises(StateError, match="^state: must be 4 numbers"):
        sup.decide(ESTIMATES[0], [1.0, 2.0], 0.0)
    with pytest.raises(StateError, match=r"^estimate_index\[1\]: "):
        sup.decide_batch(np.array([0, 3]), np.array([x, x]), np.zeros(2))
    with pytest.raises(StateError, match=r"^states\[1\]\[3\]: speed"):
        sup.decide_batch(np.array([0, 0]), np.array([x, [400.0, 10.0, 400.0, 0.5]]), np.zeros(2))
    with pytest.raises(StateError, match="^states: must have shape"):
        sup.decide_batch(np.array([0]), np.zeros((1, 3)), np.zeros(1))
    with pytest.raises(StateError, match="^estimate_index: "):
        sup.decide_batch(np.array([0.0]), np.array([x]), np.zeros(1))


# ----------------------------------------------------------------------------------------------
# the admissible set
# ----------------------------------------------------------------------------------------------


def plan_window(x: np.ndarray, u: float, dt: float, u_cont: float) -> tuple[float, float]:
    """Vehicle-1 window of "u for dt then u_cont" rebuilt from advance + occupancy_window."""
    e_u, f_u = (float(t) for t in occupancy_window(V1, x[0], x[1], u, L, U))
    p, v = advance(V1, x[0], x[1], u, dt)
    e_c, f_c = (float(t) + dt for t in occupancy_window(V1, p, v, u_cont, L, U))
    e = e_u if e_u <= dt else e_c
    f = f_u if f_u <= dt else f_c
    return e, f


def test_admissible_set_matches_plan_windows() -> None:
    """u admissible ⟺ plan AFTER or plan BEFORE misses vehicle 2's window (away from u*, u**)."""
    rng = np.random.default_rng(1)
    states = random_states(rng, 300, p1=(350, 530), p2=(350, 530))
    us = np.linspace(-1.0, 1.0, 41)
    n_mixed = 0
    for dt in (0.1, 1.0):
        sup = supervisor(dt)
        lo, hi = BOUNDS[ESTIMATES[0]]
        for x in states:
            parts = sup.admissible(ESTIMATES[0], x)
            t_a = float(occupancy_window(V2, x[2], x[3], hi, L, U)[0])
            t_b = float(occupancy_window(V2, x[2], x[3], lo, L, U)[1])
            n_mixed += len(parts) == 2 or (len(parts) == 1 and parts[0] != (-1.0, 1.0))
            for u in us:
                e_after = plan_window(x, u, dt, -1.0)[0]
                f_before = plan_window(x, u, dt, 1.0)[1]
                safe = e_after > t_b or f_before < t_a or x[0] > U or x[2] > U
                in_parts = any(a <= u <= b for a, b in parts)
                near = any(min(abs(u - a), abs(u - b)) < 1e-9 for a, b in parts)
                if not near:
                    assert in_parts == safe, (x, u, parts)
            # the admissible set is never empty outside the capture set (Thm. 2, sampled)
            if not sup.capture_set(ESTIMATES[0]).contains(x):
                assert parts, x
    assert n_mixed > 15  # thresholds strictly inside U are exercised


def test_far_from_capture_set_driver_passes_untouched() -> None:
    rng = np.random.default_rng(2)
    sup = supervisor(0.1)
    states = random_states(rng, 20_000, p1=(0, 560), p2=(0, 560))
    t1_out_slow = occupancy_window(V1, states[:, 0], states[:, 1], -1.0, L, U)[1]
    t1_in_fast = occupancy_window(V1, states[:, 0], states[:, 1], 1.0, L, U)[0]
    t_a = occupancy_window(V2, states[:, 2], states[:, 3], 1.0, L, U)[0]
    t_b = occupancy_window(V2, states[:, 2], states[:, 3], -1.0, L, U)[1]
    far = (t1_out_slow + 1.0 < t_a) | (t1_in_fast > t_b + 1.0)
    far |= (states[:, 0] > U) | (states[:, 2] > U)
    assert far.sum() > 2000
    xs = states[far]
    ud = rng.uniform(-1.0, 1.0, len(xs))
    u, over = sup.decide_batch(np.zeros(len(xs), dtype=np.int64), xs, ud)
    assert not over.any() and np.array_equal(u, ud)
    for x in xs[:50]:
        assert sup.admissible(ESTIMATES[0], x) == [(-1.0, 1.0)]


def test_decisions_nearest_admissible_and_scalar_batch_agree() -> None:
    rng = np.random.default_rng(3)
    sup = supervisor(0.1)
    est = np.repeat(np.arange(3), 400)
    states = np.concatenate([near_boundary(sup.capture_set(e), rng, 400) for e in sup.estimates])
    ud = rng.uniform(-1.0, 1.0, len(states))
    u_b, o_b = sup.decide_batch(est, states, ud)
    n_over = n_fallback = 0
    for i in range(len(states)):
        d = sup.decide(sup.estimates[est[i]], states[i], ud[i])
        assert isinstance(d, SupervisorDecision)
        assert (d.u, d.overridden) == (u_b[i], o_b[i])
        parts = sup.admissible(sup.estimates[est[i]], states[i])
        in_parts = any(a <= ud[i] <= b for a, b in parts)
        assert d.overridden == (not in_parts) or min(
            abs(ud[i] - a) for p in parts for a in p) < 1e-9
        if not d.overridden:
            assert d.u == ud[i]
        elif parts:
            n_over += 1
            dist = min(0.0 if a <= ud[i] <= b else min(abs(ud[i] - a), abs(ud[i] - b))
                       for a, b in parts)
            assert any(a <= d.u <= b for a, b in parts)
            assert abs(d.u - ud[i]) <= dist + 1e-9
        else:  # no admissible input: eq. (4) bang-bang
            n_fallback += 1
            assert d.u in (-1.0, 1.0)
            assert sup.capture_set(sup.estimates[est[i]]).contains(states[i])
    assert n_over > 20 and n_fallback > 20


def test_eq4_fallback_on_the_boundary_of_pre_low() -> None:
    """On ∂Pre_L (braking only just fails in continuous time) the fallback brakes (eq. (4))."""
    sup = supervisor(0.1)
    cap = sup.capture_set(ESTIMATES[0])
    # vehicle 2 far ahead in time, vehicle 1 behind: bisect p1 to the boundary of Pre_L
    x = np.array([0.0, 20.0, 450.0, 20.0])
    a, b = 0.0, 480.0  # p1 = 0: outside Pre_L (brake, vehicle 2 gone first); 480: inside
    assert not cap.pre_low.contains(np.array([a, 20.0, 450.0, 20.0]))
    assert cap.contains(np.array([b, 20.0, 450.0, 20.0]))
    for _ in range(80):
        m = 0.5 * (a + b)
        if cap.pre_low.contains(np.array([m, 20.0, 450.0, 20.0])):
            b = m
        else:
            a = m
    x[0] = b
    assert cap.contains(x)  # on the boundary: captured (closed set)
    d = sup.decide(ESTIMATES[0], x, 1.0)
    assert d == SupervisorDecision(-1.0, True)
    x[0] = a - 1e-3  # just outside: braking admissible, the driver's throttle is refused
    d = sup.decide(ESTIMATES[0], x, 1.0)
    assert d.overridden and d.u < 1.0


# ----------------------------------------------------------------------------------------------
# closed loop
# ----------------------------------------------------------------------------------------------


def adversary_accel(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Vehicle 2 aims at the middle of the zone when vehicle 1 (at its speed) is in the middle."""
    t1 = np.maximum((0.5 * (L + U) - x[:, 0]) / x[:, 1], 1e-3)
    a = 2.0 * (0.5 * (L + U) - x[:, 2] - x[:, 3] * t1) / t1**2
    return np.clip(a, lo, hi)


def adversary_driver(x: np.ndarray) -> np.ndarray:
    t2 = np.maximum((0.5 * (L + U) - x[:, 2]) / x[:, 3], 1e-3)
    u = 2.0 * (0.5 * (L + U) - x[:, 0] - x[:, 1] * t2) / t2**2 + V1.k2 * x[:, 1] ** 2
    return np.clip(u, -1.0, 1.0)


def run_closed_loop(dt: float, seed: int, supervised: bool = True, n: int = 400,
                    horizon: float = 60.0, kinds: tuple[int, ...] = (0, 1, 2, 3)) -> dict:
    """Closed loop from random states outside Ĉ; vehicle-2 behaviour per trajectory:
    0 adversarial, 1 bang-bang, 2 random, 3 constant (all within the current estimate's bounds).
    Drivers: adversarial on even trajectories, random on odd ones.
    """
    rng = np.random.default_rng(seed)
    sup = supervisor(dt)
    caps = [sup.capture_set(e) for e in sup.estimates]
    bounds = np.array([sup.accel_of(e) for e in sup.estimates])
    x = random_states(rng, 4 * n, p1=(300, 500), p2=(300, 500))
    x = x[~caps[0].contains(x)][:n]
    n = len(x)
    kind = np.array(kinds)[np.arange(n) % len(kinds)]
    even = np.arange(n) % 2 == 0
    # estimate schedule: {a,b,c} -> {b,c} -> {b} at random steps (estimates only shrink)
    n_steps = int(round(horizon / dt))
    k1 = rng.integers(0, n_steps, n)
    k2 = k1 + rng.integers(0, n_steps, n)
    n_sub = max(4, int(round(dt / 0.02)))
    h = dt / n_sub
    collided = np.zeros(n, dtype=bool)
    violations = 0
    overridden = np.zeros(n, dtype=bool)
    a_fixed = rng.uniform(size=n)
    pick = rng.uniform(size=n) < 0.5
    in_bad = GAME.unsafe.contains
    for k in range(n_steps):
        est = (k >= k1).astype(np.int64) + (k >= k2)
        lo, hi = bounds[est, 0], bounds[est, 1]
        ud = np.where(even, adversary_driver(x), rng.uniform(-1.0, 1.0, n))
        if supervised:
            u, o = sup.decide_batch(est, x, ud)
            overridden |= o
            if k % 50 == 0:  # the scalar path agrees with the batch path
                for i in range(0, n, 41):
                    d = sup.decide(sup.estimates[est[i]], x[i], ud[i])
                    assert (d.u, d.overridden) == (u[i], o[i])
        else:
            u = ud
        for _ in range(n_sub):
            pick ^= rng.uniform(size=n) < 0.05
            a2 = np.select(
                [kind == 0, kind == 1, kind == 2],
                [adversary_accel(x, lo, hi), np.where(pick, hi, lo), rng.uniform(lo, hi)],
                lo + a_fixed * (hi - lo),
            )
            p1, v1 = advance(V1, x[:, 0], x[:, 1], u, h)
            p2, v2 = advance(V2, x[:, 2], x[:, 3], a2, h)
            x = np.column_stack([p1, v1, p2, v2])
            collided |= in_bad(x)
        if supervised:
            est_next = (k + 1 >= k1).astype(np.int64) + (k + 1 >= k2)
            for j, cap in enumerate(caps):
                violations += int(cap.contains(x[est_next == j]).sum())
    return {"collided": collided, "violations": violations, "overridden": overridden, "n": n,
            "kind": kind}


@pytest.mark.parametrize("dt", [0.05, 0.1, 0.5, 1.0])
def test_closed_loop_never_collides(dt: float) -> None:
    res = run_closed_loop(dt, seed=int(dt * 100), n=240 if dt < 0.1 else 400)
    assert res["n"] > 200
    assert not res["collided"].any()
    assert res["violations"] == 0  # every post-step state is outside the capture set
    # the supervisor was active, against every vehicle-2 behaviour
    assert res["overridden"].mean() > 0.15 and res["overridden"][res["kind"] == 0].mean() > 0.3
    assert all(res["overridden"][res["kind"] == k].any() for k in range(4))


def test_unsupervised_loop_collides() -> None:
    """The scenario is dangerous: without the supervisor the adversarial pair often collides."""
    res = run_closed_loop(0.1, seed=0, supervised=False, n=200, kinds=(0,))
    assert res["collided"][::2].mean() > 0.2
