"""hmhs.kinematics: closed forms against numerical integration, vehicles that stop (vmin = 0)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hmhs.errors import ModelError, StateError
from hmhs.kinematics import (
    LongitudinalDynamics,
    advance,
    band_window,
    occupancy_window,
    state_after,
    time_past,
    time_to,
)

SEED = 20261216


def _integrate(dyn: LongitudinalDynamics, v0: float, u: float, t_end: float) -> tuple[float, float]:
    """Reference: RK45 on the saturated ODE (tight tolerances), position and speed at t_end."""

    def f(_t: float, y: np.ndarray) -> list[float]:
        return [y[1], float(dyn.rate(np.array(y[1]), np.array(u)))]

    sol = solve_ivp(f, (0.0, t_end), [0.0, v0], rtol=1e-10, atol=1e-10, max_step=0.05)
    return float(sol.y[0, -1]), float(np.clip(sol.y[1, -1], dyn.vmin, dyn.vmax))


@pytest.mark.parametrize("vmin", [0.0, 2.0])
def test_advance_matches_integration(vmin: float) -> None:
    rng = np.random.default_rng(SEED)
    print("seed", SEED)
    for _ in range(25):
        dyn = LongitudinalDynamics(vmin, 30.0, k1=1.0, k2=float(rng.choice([0.0, 1e-3])), k3=0.0)
        v0 = float(rng.uniform(vmin, 30.0))
        u = float(rng.uniform(-3.0, 3.0))
        t = float(rng.uniform(0.1, 8.0))
        p, v = advance(dyn, 0.0, v0, u, t)
        p_ref, v_ref = _integrate(dyn, v0, u, t)
        assert abs(float(p) - p_ref) < 1e-4 * (1 + abs(p_ref))
        assert abs(float(v) - v_ref) < 1e-4 * (1 + abs(v_ref))


@pytest.mark.parametrize("k2", [0.0, 1e-3])
def test_stopping_vehicle_times_are_infinite_beyond_its_stop(k2: float) -> None:
    dyn = LongitudinalDynamics(0.0, 30.0, k2=k2)
    prm = np.array(dyn.params)
    v0, u = 10.0, -2.0
    # stopping distance from the closed form, then checked against advance over a long time
    p_stop, v_stop = advance(dyn, 0.0, v0, u, 1000.0)
    assert float(v_stop) == 0.0
    d = float(p_stop)
    if k2 == 0.0:
        assert d == pytest.approx(v0**2 / 4.0)
    c = dyn.drive(u)
    assert math.isfinite(time_to(c, k2, v0, 0.0, 30.0, 0.999 * d))
    assert time_to(c, k2, v0, 0.0, 30.0, 1.001 * d) == math.inf
    assert time_past(c, k2, v0, 0.0, 30.0, 1.001 * d) == math.inf  # stops before: never past
    assert math.isfinite(time_past(c, k2, v0, 0.0, 30.0, 0.999 * d))
    # a stopped vehicle: never reaches anything ahead, stays at or before every point ahead
    assert time_to(c, k2, 0.0, 0.0, 30.0, 1.0) == math.inf
    assert time_past(c, k2, 0.0, 0.0, 30.0, 0.0) == math.inf
    assert state_after(c, k2, 0.0, 0.0, 30.0, 5.0) == (0.0, 0.0)
    # accelerating from a standstill is finite
    assert math.isfinite(time_to(dyn.drive(1.0), k2, 0.0, 0.0, 30.0, 50.0))
    # windows: stops before the zone -> empty (t_in = inf); stops inside -> t_out = inf
    t_in, t_out = occupancy_window(dyn, 0.0, v0, u, 1.5 * d, 2 * d)
    assert float(t_in) == math.inf
    t_in, t_out = occupancy_window(dyn, 0.0, v0, u, 0.5 * d, 2 * d)
    assert math.isfinite(float(t_in)) and float(t_out) == math.inf
    # band window: an agent that may brake to a stop may stay in the zone for ever
    a, b = band_window(prm, 0.0, v0, 0.5 * d, 2.0 * d, -2.0, 1.0)
    assert math.isfinite(a) and b == math.inf


def test_vmin_zero_allowed_negative_refused() -> None:
    LongitudinalDynamics(0.0, 5.0)
    with pytest.raises(ModelError, match="^vmin: must be >= 0"):
        LongitudinalDynamics(-0.1, 5.0)
    with pytest.raises(StateError, match="^v: speed must be"):
        advance(LongitudinalDynamics(0.0, 5.0), 0.0, -1.0, 0.0, 1.0)


def test_prop15_game_refuses_stopping_vehicles() -> None:
    from hmhs.pre.order import TwoAgentGame

    with pytest.raises(ModelError, match=r"^agent2\.vmin: must be > 0"):
        TwoAgentGame(LongitudinalDynamics(2.0, 30.0), -1.0, 1.0, (0.0, 1.0),
                     LongitudinalDynamics(0.0, 30.0), (0.0, 1.0))
