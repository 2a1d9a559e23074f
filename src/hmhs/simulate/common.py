"""What both forms of the closed loop share: the policy types, the exact in-step collision test and
the checks of batch inputs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs.errors import StateError, field_error

DisturbancePolicy = str | float | Callable[[float, np.ndarray, np.ndarray], Any]
InputPolicy = float | Callable[[float, np.ndarray], Any]
SwitchPolicy = Callable[[float, np.ndarray, np.ndarray], Any]


def zone_hits(dt: float, ego: Any, agent: Any, ego_zone: tuple[float, float],
              agent_zone: tuple[float, float], ego0: np.ndarray, ego_p1: np.ndarray,
              agent0: np.ndarray, agent_p1: np.ndarray, u: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Whether the ego and one agent are in their zone intervals at a common time of one step.

    Each position is nondecreasing, so under its constant input a vehicle occupies its interval
    ``[L, U]`` during one closed window ``[t_in, t_out]`` (``hmhs.kinematics.occupancy_window``,
    closed form; a vehicle that stops before it never enters). The step ``[0, dt]`` collides iff
    ``max(t_in_ego, t_in_agent) <= min(t_out_ego, t_out_agent, dt)``, compared with the guard
    band of ``tolerances.guard`` in the direction that reports a collision (never misses one).

    Parameters
    ----------
    dt : float
        Length of the step.
    ego, agent : LongitudinalDynamics
    ego_zone, agent_zone : (float, float)
        The zone's intervals on the two paths.
    ego0, agent0 : (n, 2) arrays
        ``(p, v)`` at the start of the step.
    ego_p1, agent_p1 : (n,) arrays
        Positions at its end (only to prefilter).
    u : (n,) array
        The ego's input over the step.
    acc : (n,) array
        The agent's acceleration over the step.

    Returns
    -------
    (n,) bool
    """
    from hmhs.kinematics import occupancy_window

    g_pos = tolerances.POSITION_ATOL
    cand = ((ego0[:, 0] <= ego_zone[1] + g_pos) & (ego_p1 >= ego_zone[0] - g_pos)
            & (agent0[:, 0] <= agent_zone[1] + g_pos) & (agent_p1 >= agent_zone[0] - g_pos))
    hit = np.zeros(ego0.shape[0], dtype=bool)
    if not np.any(cand):
        return hit
    c = np.flatnonzero(cand)
    in0, out0 = occupancy_window(ego, ego0[c, 0], ego0[c, 1], np.asarray(u, dtype=float)[c], *ego_zone)
    in1, out1 = occupancy_window(agent, agent0[c, 0], agent0[c, 1], np.asarray(acc, dtype=float)[c],
                                 *agent_zone)
    start = np.maximum(in0, in1)
    end = np.minimum(np.minimum(out0, out1), dt)
    hit[c] = start <= end + tolerances.guard(dt)
    return hit


def as_batch(value: Any, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise field_error(StateError, name, f"must be a scalar or have shape ({n},)", arr.shape)
    if not np.all(np.isfinite(arr)):
        raise field_error(StateError, name, "must be finite")
    return arr


def check_range(arr: np.ndarray, lo: float, hi: float, name: str) -> None:
    g = tolerances.guard(max(abs(lo), abs(hi)), atol=tolerances.POSITION_ATOL)
    bad = (arr < lo - g) | (arr > hi + g)
    if np.any(bad):
        raise field_error(StateError, name, f"must lie in [{lo}, {hi}]", float(arr[bad][0]))
