"""The wall model of issue 14: a vehicle braking before a wall, two hidden modes (tests, tutorial).

x = (p, v), p'' = u + beta_q + d, speed saturated to [0, vmax] as in eq. (1)-(2) (written with
``np.where``, a discontinuous right-hand side), Bad = {p >= wall}, estimates {a, b} -> {b}.

Analytic capture set of an estimate E (stopping distance): the best braking decelerates at
``a_E = -(u_low + max_{q in E} beta_q + d_bar) > 0`` (the adversary pushes with the largest
mode offset and disturbance); the vehicle reaches the wall iff ``p + v^2 / (2 a_E) >= wall``.
For {a, b} -> {b}: C_{a,b} = Pre({a,b}, Bad) (the braking trajectory keeps p + v^2/(2 a_{ab})
below the wall, hence outside C_b, whose a_b >= a_{ab}), C_b = Pre({b}, Bad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmhs.estimator import Estimator
from hmhs.model import HiddenModeSystem
from hmhs.sets import Box, Grid

INF = np.inf
AB, B = frozenset({"a", "b"}), frozenset({"b"})


@dataclass(frozen=True)
class WallParams:
    wall: float = 30.0
    vmax: float = 10.0
    u_low: float = -2.0
    u_high: float = 1.0
    beta_a: float = 0.5
    beta_b: float = -0.3
    d_bar: float = 0.2

    def decel(self, modes) -> float:
        betas = {"a": self.beta_a, "b": self.beta_b}
        return -(self.u_low + max(betas[q] for q in modes) + self.d_bar)


def wall_system(p: WallParams = WallParams()) -> HiddenModeSystem:
    def mode(beta):
        def f(x, u, d):
            v = x[..., 1]
            a = u[..., 0] + beta + d[..., 0]
            a = np.where(((v <= 0) & (a < 0)) | ((v >= p.vmax) & (a > 0)), 0.0, a)
            return np.stack(np.broadcast_arrays(v, a), axis=-1)

        return f

    return HiddenModeSystem(
        ["a", "b"],
        ["to_b"],
        {("a", "to_b"): "b"},
        {"a": mode(p.beta_a), "b": mode(p.beta_b)},
        2,
        Box([p.u_low], [p.u_high]),
        Box([-p.d_bar], [p.d_bar]),
        Box([p.wall, -INF], [INF, INF]),
        state_names=("p", "v"),
    )


def wall_estimator(system: HiddenModeSystem) -> Estimator:
    return Estimator([AB, B], ["detect_b"], {(AB, "detect_b"): B}, system=system)


def wall_grid(p: WallParams = WallParams(), shape=(61, 21)) -> Grid:
    return Grid([0.0, 0.0], [p.wall + 6.0, p.vmax], shape)


def exact_wall(p: WallParams, grid: Grid, modes) -> np.ndarray:
    """Analytic capture set of estimate ``modes`` at the grid nodes (module docstring)."""
    x = grid.nodes()
    return x[..., 0] + x[..., 1] ** 2 / (2 * p.decel(modes)) >= p.wall


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return np.count_nonzero(a & b) / max(1, np.count_nonzero(a | b))


def drive(sup, x0, steps, rng, p: WallParams):
    """Reckless driver (full throttle) under ``sup`` (estimate {a, b}), worst-case-ish random
    disturbances, fine Euler steps: the largest position reached and the decisions."""
    f = wall_system(p).dynamics["a"]
    x = np.asarray(x0, float)
    max_p, decisions = x[0], []
    for _ in range(steps):
        dec = sup.decide(AB, x, [p.u_high])
        decisions.append(dec)
        for _ in range(10):
            d = p.d_bar if rng.random() < 0.8 else -p.d_bar
            x = x + 0.02 * f(x[None], np.atleast_1d(dec.u)[None], np.array([[d]]))[0]
            x[1] = min(max(x[1], 0.0), p.vmax)
            max_p = max(max_p, x[0])
    return max_p, decisions
