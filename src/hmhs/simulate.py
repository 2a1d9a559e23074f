"""Closed-loop simulation of the two-vehicle intersection game, batch first.

N episodes run in lockstep (N = 1 is the scalar case); every per-step operation is a NumPy call
on arrays of length N, so the Python work per step does not grow with N.

One sampling period [t_k, t_k+1], t_k = k dt, of the loop (Sec. VIII, Fig. 3):

1. the estimator observes x(t_k) (``OnlineEstimate`` + the detection rule, Def. 10) and updates
   its estimate q̂(t_k);
2. the driver of vehicle 1 proposes u_des; the supervisor (eq. (3)-(4), Thm. 2) returns the
   applied u (u_des unless it overrides) from (q̂(t_k), x(t_k)); with no supervisor u = u_des;
3. the hidden driver of vehicle 2 is in mode q_k (mode chain a -> c -> b; a switch takes effect
   at the first sample at or after its switch time) and the disturbance d_k is held constant;
4. both vehicles are advanced exactly (``hmhs.kinematics.advance``, saturation included): vehicle 1
   under the constant input u, vehicle 2 under the constant acceleration β_{q_k} + d_k;
5. a collision is detected exactly between samples: each position is strictly increasing
   (speeds >= vmin > 0), so the set of times in [t_k, t_k+1] at which vehicle i is inside its
   conflict interval is one closed interval, known in closed form under the constant input of the
   step (``hmhs.kinematics.occupancy_window``); the episode collides when the two intersect
   (guard band ``tolerances.guard``, in the direction that reports the collision).

Minimum separation: with d_i = max(L_i − p_i, p_i − U_i) the signed distance of agent i to its
conflict interval (> 0 outside, <= 0 inside), the separation is s = max(d1, d2), i.e. the
L∞ distance in the (p1, p2) plane to the conflict box when outside it; s > 0 iff no collision at
that instant. ``min_separation`` is the minimum of s over the sample instants; because collisions
are checked between samples too, an episode with an in-step collision has its minimum separation
capped at 0 (the continuous-time minimum is then <= 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs.errors import ConfigError, StateError, field_error

DisturbancePolicy = str | float | Callable[[float, np.ndarray, np.ndarray], Any]
InputPolicy = float | Callable[[float, np.ndarray], Any]
SwitchPolicy = Callable[[float, np.ndarray, np.ndarray], Any]


@dataclass(frozen=True)
class TwoVehicleLoop:
    """The plant, estimator and supervisor of a two-vehicle closed loop.

    Built for the intersection by ``hmhs.examples.intersection.closed_loop``.

    Parameters
    ----------
    agent1, agent2 : LongitudinalDynamics
        Vehicle 1 (input u) and vehicle 2 (input = its acceleration β_q + d).
    conflict1, conflict2 : (float, float)
        Conflict intervals [L1, U1], [L2, U2].
    u_bounds : (float, float)
        Input range of vehicle 1.
    modes : tuple of str
        Modes of vehicle 2 along its chain (a, c, b): only forward switches are possible.
    beta : tuple of float
        Nominal acceleration per mode (same order as ``modes``).
    d_bar : float
        Disturbance bound, d in [−d̄, d̄].
    dt : float
        Sampling period.
    estimator : Estimator
    rule_factory : callable
        Returns a fresh ``DetectionRule`` for each simulation.
    supervisor : OrderSupervisor or None
        None simulates the driver alone.
    capture : Mapping[frozenset, capture set], optional
        Capture sets per estimate (for the recorded membership x ∈ Ĉ_q̂).
    estimate_names : tuple of str, optional
        Display names of the estimates (default: sorted mode names).
    """

    agent1: Any
    agent2: Any
    conflict1: tuple[float, float]
    conflict2: tuple[float, float]
    u_bounds: tuple[float, float]
    modes: tuple[str, ...]
    beta: tuple[float, ...]
    d_bar: float
    dt: float
    estimator: Any
    rule_factory: Callable[[], Any]
    supervisor: Any = None
    capture: Mapping[frozenset, Any] | None = None
    estimate_names: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Scenario:
    """What happens in a run: initial states, the hidden driver, the driver of vehicle 1.

    Parameters
    ----------
    initial_state : array-like, (4,) or (N, 4)
        (p1, v1, p2, v2) at t = 0; speeds must lie in [vmin, vmax].
    switch_times : array-like (K-1,) or (N, K-1), or callable
        Times of the switches along the mode chain (a -> c at t_ac, c -> b at t_cb; nondecreasing;
        ``inf`` = never; t_ac = 0 starts in c). A switch takes effect at the first sample
        t_k >= t_switch. A callable ``(t, states (N, 4), mode (N,)) -> (N,) int`` instead returns
        how many switches happen at t_k (feedback-timed, e.g. adversarial, switching).
    duration : float
        Simulated time; ``round(duration / dt)`` steps.
    desired_input : float or callable
        Vehicle 1's driver: a constant, or ``(t, states (N, 4)) -> (N,)``.
    disturbance : "uniform", "bang-bang", float or callable
        d_k per step and episode: uniform on [−d̄, d̄], uniformly ±d̄, a constant, or
        ``(t, states (N, 4), mode (N,)) -> (N,)`` (adversaries allowed). Held over the step.
    seed : int
        Seed of the NumPy generator used by the random disturbance policies (recorded).
    episodes : int, optional
        Number of episodes when ``initial_state`` and ``switch_times`` are single (default: their
        broadcast batch size).
    """

    initial_state: Any
    switch_times: Any = (math.inf, math.inf)
    duration: float = 60.0
    desired_input: InputPolicy = 0.0
    disturbance: DisturbancePolicy = "uniform"
    seed: int = 0
    episodes: int | None = None


@dataclass
class SimulationResult:
    """Recorded closed-loop runs (N episodes, S steps; trajectory arrays None unless recorded).

    Attributes
    ----------
    time : (S+1,) sample instants t_k = k dt.
    states : (N, S+1, 4) x(t_k).
    modes : (N, S) index (into ``mode_names``) of vehicle 2's mode during [t_k, t_k+1).
    estimates : (N, S+1) index (into ``estimate_names``) of q̂(t_k) after observing x(t_k).
    in_capture : (N, S+1) x(t_k) ∈ Ĉ_{q̂(t_k)}.
    beta : (N, S+1) the detection rule's average acceleration (NaN before a full window).
    u_desired, u_applied, overridden, disturbance : (N, S) per step.
    collision : (N,) any collision, exact between samples. collision_time : (N,) start of the
        first colliding step (NaN if none). min_separation : (N,) see the module docstring.
    overrides : (N,) number of overridden steps. estimate_switch_times : (N, M) first time each
        estimate is held (NaN if never). mode_switch_times : (N, K-1) effective switch times.
    initial_in_capture : (N,) x(0) ∈ Ĉ_{q̂(0)}. final_state : (N, 4).
    """

    dt: float
    steps: int
    seed: int
    supervised: bool
    mode_names: tuple[str, ...]
    estimate_names: tuple[str, ...]
    time: np.ndarray
    collision: np.ndarray
    collision_time: np.ndarray
    min_separation: np.ndarray
    overrides: np.ndarray
    estimate_switch_times: np.ndarray
    mode_switch_times: np.ndarray
    initial_in_capture: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None = None
    modes: np.ndarray | None = None
    estimates: np.ndarray | None = None
    in_capture: np.ndarray | None = None
    beta: np.ndarray | None = None
    u_desired: np.ndarray | None = None
    u_applied: np.ndarray | None = None
    overridden: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        """Number of episodes N."""
        return int(self.collision.shape[0])

    def conflict_times(self, episode: int = 0) -> dict[str, list[float | None]]:
        """First sample instants at which each vehicle is at/after L_i and after U_i (recorded)."""
        if self.states is None:
            raise field_error(ConfigError, "result", "must be recorded (simulate(..., record=True))")
        out: dict[str, list[float | None]] = {}
        for name, col, (lo, hi) in (
            ("vehicle1", 0, self.extra["conflict1"]),
            ("vehicle2", 2, self.extra["conflict2"]),
        ):
            p = self.states[episode, :, col]
            times: list[float | None] = []
            for k in (np.flatnonzero(p >= lo), np.flatnonzero(p > hi)):
                times.append(round(float(self.time[k[0]]), 9) if k.size else None)
            out[name] = times
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: per-episode values when N = 1, aggregates otherwise."""

        def t_or_none(v: float) -> float | None:
            return None if not np.isfinite(v) else round(float(v), 9)

        out: dict[str, Any] = {
            "episodes": self.episodes,
            "steps": self.steps,
            "dt": self.dt,
            "duration": self.steps * self.dt,
            "seed": self.seed,
            "supervised": self.supervised,
            "collision": bool(np.any(self.collision)),
            "collisions": int(np.sum(self.collision)),
            "overrides": int(np.sum(self.overrides)),
            "min_separation": float(np.min(self.min_separation)),
            "initially_safe": int(np.sum(~self.initial_in_capture)),
        }
        if self.episodes == 1:
            out["collision_time"] = t_or_none(self.collision_time[0])
            out["estimate_switch_times"] = {
                name: t_or_none(self.estimate_switch_times[0, j])
                for j, name in enumerate(self.estimate_names)
            }
            out["mode_switch_times"] = {
                f"{a}->{b}": t_or_none(self.mode_switch_times[0, j])
                for j, (a, b) in enumerate(zip(self.mode_names, self.mode_names[1:], strict=False))
            }
            out["final_state"] = [float(v) for v in self.final_state[0]]
            if self.states is not None:
                out["conflict_times"] = self.conflict_times()
        else:
            reached = np.isfinite(self.estimate_switch_times)
            out["estimate_switch_times"] = {
                name: {
                    "fraction_reached": float(np.mean(reached[:, j])),
                    "median": t_or_none(np.median(self.estimate_switch_times[reached[:, j], j]))
                    if np.any(reached[:, j])
                    else None,
                }
                for j, name in enumerate(self.estimate_names)
            }
        return out


# --- helpers --------------------------------------------------------------------------------


def _advance(dyn: Any, p: np.ndarray, v: np.ndarray, u: np.ndarray, dt: float):
    from hmhs.kinematics import advance

    # full-size arrays: numba warns on read-only broadcast views
    return advance(dyn, p, v, np.array(u, dtype=float), np.full(p.shape, dt))


def step_collision(
    loop: TwoVehicleLoop,
    x0: np.ndarray,
    x1: np.ndarray,
    u: np.ndarray,
    accel2: np.ndarray,
) -> np.ndarray:
    """Whether both vehicles are in their conflict intervals at a common time of one step.

    Each position is strictly increasing (speed >= vmin > 0), so under its constant input vehicle
    i occupies [L_i, U_i] exactly during one closed window [t_in_i, t_out_i]
    (``hmhs.kinematics.occupancy_window``, closed form). The step [0, dt] collides iff
    max(t_in_1, t_in_2) <= min(t_out_1, t_out_2, dt), compared with the guard band of
    ``tolerances.guard`` in the direction that reports a collision (never misses one).

    Parameters
    ----------
    x0, x1 : (N, 4) states at the start and end of the step (x1 only prefilters).
    u : (N,) vehicle 1's input, accel2 : (N,) vehicle 2's acceleration, both held over the step.

    Returns
    -------
    (N,) bool
    """
    from hmhs.kinematics import occupancy_window

    (l1, h1), (l2, h2) = loop.conflict1, loop.conflict2
    g_pos = tolerances.POSITION_ATOL
    cand = (
        (x0[:, 0] <= h1 + g_pos)
        & (x1[:, 0] >= l1 - g_pos)
        & (x0[:, 2] <= h2 + g_pos)
        & (x1[:, 2] >= l2 - g_pos)
    )
    out = np.zeros(x0.shape[0], dtype=bool)
    if not np.any(cand):
        return out
    a = x0[cand]
    in1, out1 = occupancy_window(loop.agent1, a[:, 0], a[:, 1], u[cand], l1, h1)
    in2, out2 = occupancy_window(loop.agent2, a[:, 2], a[:, 3], accel2[cand], l2, h2)
    start = np.maximum(in1, in2)
    end = np.minimum(np.minimum(out1, out2), loop.dt)
    out[cand] = start <= end + tolerances.guard(loop.dt)
    return out


def separation(loop: TwoVehicleLoop, x: np.ndarray) -> np.ndarray:
    """s = max(d1, d2), d_i = max(L_i − p_i, p_i − U_i): > 0 iff (p1, p2) is outside the box."""
    (l1, h1), (l2, h2) = loop.conflict1, loop.conflict2
    d1 = np.maximum(l1 - x[..., 0], x[..., 0] - h1)
    d2 = np.maximum(l2 - x[..., 2], x[..., 2] - h2)
    return np.maximum(d1, d2)


def _as_batch(value: Any, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise field_error(StateError, name, f"must be a scalar or have shape ({n},)", arr.shape)
    if not np.all(np.isfinite(arr)):
        raise field_error(StateError, name, "must be finite")
    return arr


def _check_range(arr: np.ndarray, lo: float, hi: float, name: str) -> None:
    g = tolerances.guard(max(abs(lo), abs(hi)), atol=tolerances.POSITION_ATOL)
    bad = (arr < lo - g) | (arr > hi + g)
    if np.any(bad):
        raise field_error(StateError, name, f"must lie in [{lo}, {hi}]", float(arr[bad][0]))


# --- the loop -------------------------------------------------------------------------------


def simulate(loop: TwoVehicleLoop, scenario: Scenario, *, record: bool = True) -> SimulationResult:
    """Run ``scenario`` on ``loop`` (N episodes in lockstep).

    Parameters
    ----------
    loop : TwoVehicleLoop
    scenario : Scenario
    record : bool
        Keep the per-step arrays (memory N x S); False keeps the per-episode results only (for
        large campaigns).

    Returns
    -------
    SimulationResult

    Raises
    ------
    StateError
        Initial states, inputs or disturbances of the wrong shape, non-finite or out of range.
    ConfigError
        Bad duration, switch times or policy names.
    """
    from hmhs.estimator import OnlineEstimate

    dt = float(loop.dt)
    if not (isinstance(scenario.duration, (int, float)) and math.isfinite(scenario.duration)):
        raise field_error(ConfigError, "duration", "must be a finite number", scenario.duration)
    steps = round(scenario.duration / dt)
    if steps < 1:
        raise field_error(ConfigError, "duration", f"must be >= dt = {dt}", scenario.duration)
    n_modes = len(loop.modes)

    x0 = np.asarray(scenario.initial_state, dtype=float)
    if x0.ndim == 1:
        x0 = x0[None, :]
    if x0.ndim != 2 or x0.shape[1] != 4:
        raise field_error(StateError, "initial_state", "must have shape (4,) or (N, 4)", x0.shape)
    switch_cb: SwitchPolicy | None = None
    if callable(scenario.switch_times):
        switch_cb = scenario.switch_times
        sw = None
    else:
        sw = np.asarray(scenario.switch_times, dtype=float)
        if sw.ndim == 1:
            sw = sw[None, :]
        if sw.ndim != 2 or sw.shape[1] != n_modes - 1:
            raise field_error(
                ConfigError, "switch_times", f"must have shape ({n_modes - 1},) or (N, {n_modes - 1})",
                sw.shape,
            )
        if np.any(np.isnan(sw)) or np.any(sw < 0) or np.any(sw[:, 1:] < sw[:, :-1]):
            raise field_error(ConfigError, "switch_times", "must be >= 0 and nondecreasing", sw.tolist())
    sizes = {x0.shape[0], 1 if sw is None else sw.shape[0]}
    n = max(sizes) if scenario.episodes is None else int(scenario.episodes)
    if scenario.episodes is not None and n < 1:
        raise field_error(ConfigError, "episodes", "must be >= 1", scenario.episodes)
    if not sizes <= {1, n}:
        raise field_error(
            ConfigError, "initial_state", "batch sizes of initial_state and switch_times differ"
        )
    x = np.array(np.broadcast_to(x0, (n, 4)), dtype=float)
    if not np.all(np.isfinite(x)):
        raise field_error(StateError, "initial_state", "must be finite")
    # each speed against its own agent's bounds (the agents may differ, e.g. car and pedestrian)
    for col, agent in ((1, loop.agent1), (3, loop.agent2)):
        _check_range(
            x[:, col], float(agent.vmin), float(agent.vmax), f"initial_state[:, {col}] (speed)"
        )

    if sw is not None:
        # first sample at or after each switch time (guard: t = k dt exactly switches at k)
        with np.errstate(invalid="ignore"):
            k_sw = np.where(
                np.isfinite(sw),
                np.ceil(sw / dt - tolerances.guard(steps, atol=tolerances.TIME_ATOL)),
                steps + 1,
            )
        k_sw = np.array(np.broadcast_to(k_sw, (n, n_modes - 1)), dtype=np.int64)
    beta = np.asarray(loop.beta, dtype=float)
    u_lo, u_hi = loop.u_bounds

    rng = np.random.default_rng(scenario.seed)
    dist = scenario.disturbance
    if isinstance(dist, str) and dist not in ("uniform", "bang-bang"):
        raise field_error(
            ConfigError, "disturbance", "must be 'uniform', 'bang-bang', a number or a callable", dist
        )

    def disturbance(t: float, xs: np.ndarray, mode: np.ndarray) -> np.ndarray:
        if dist == "uniform":
            return rng.uniform(-loop.d_bar, loop.d_bar, n)
        if dist == "bang-bang":
            return np.where(rng.random(n) < 0.5, -loop.d_bar, loop.d_bar)
        d = _as_batch(dist(t, xs, mode) if callable(dist) else dist, n, "disturbance")
        _check_range(d, -loop.d_bar, loop.d_bar, "disturbance")
        return np.clip(d, -loop.d_bar, loop.d_bar)

    def desired(t: float, xs: np.ndarray) -> np.ndarray:
        des = scenario.desired_input
        u = _as_batch(des(t, xs) if callable(des) else des, n, "desired_input")
        _check_range(u, u_lo, u_hi, "desired_input")
        return np.clip(u, u_lo, u_hi)

    sup = loop.supervisor
    est = loop.estimator
    est_names = loop.estimate_names or tuple(_estimate_name(q) for q in est.modes)
    if sup is not None:
        sup_index = {q: i for i, q in enumerate(sup.estimates)}
        est_to_sup = np.array([sup_index[q] for q in est.modes], dtype=np.int64)
    rule = loop.rule_factory()
    online = OnlineEstimate(est, rule, batch=n)

    rec = record
    if rec:
        states = np.empty((n, steps + 1, 4))
        modes_rec = np.empty((n, steps), dtype=np.int8)
        est_rec = np.empty((n, steps + 1), dtype=np.int16)
        cap_rec = np.zeros((n, steps + 1), dtype=bool)
        beta_rec = np.full((n, steps + 1), np.nan)
        ud_rec = np.empty((n, steps))
        ua_rec = np.empty((n, steps))
        ov_rec = np.zeros((n, steps), dtype=bool)
        d_rec = np.empty((n, steps))

    collision = np.zeros(n, dtype=bool)
    collision_time = np.full(n, np.nan)
    min_sep = separation(loop, x)
    overrides = np.zeros(n, dtype=np.int64)
    est_switch = np.full((n, len(est.modes)), np.nan)
    mode_switch = np.full((n, n_modes - 1), np.nan)
    mode = np.zeros(n, dtype=np.int64)
    initial_in = np.zeros(n, dtype=bool)

    def observe(k: int) -> np.ndarray:
        e = np.asarray(online.update(x), dtype=np.int64)
        fresh = np.isnan(est_switch[np.arange(n), e])
        est_switch[np.flatnonzero(fresh), e[fresh]] = k * dt
        return e

    def membership(e: np.ndarray) -> np.ndarray:
        inside = np.zeros(n, dtype=bool)
        if loop.capture is None:
            return inside
        for j, q in enumerate(est.modes):
            m = e == j
            if np.any(m):
                inside[m] = np.asarray(loop.capture[q].contains(x[m]), dtype=bool)
        return inside

    for k in range(steps):
        t = k * dt
        e = observe(k)
        if k == 0:
            initial_in = membership(e)
        if rec:
            states[:, k] = x
            est_rec[:, k] = e
            cap_rec[:, k] = initial_in if k == 0 else membership(e)
            beta_rec[:, k] = rule.beta

        # hidden driver of vehicle 2: mode during [t_k, t_k+1)
        if sw is not None:
            new_mode = np.sum(k >= k_sw, axis=1)
        else:
            jumps = _as_batch(switch_cb(t, x, mode.copy()), n, "switch_times(...)")
            if np.any(jumps < 0) or np.any(jumps != np.round(jumps)):
                raise field_error(ConfigError, "switch_times(...)", "must return nonnegative integers")
            new_mode = np.minimum(mode + jumps.astype(np.int64), n_modes - 1)
        for j in range(n_modes - 1):
            crossed = (new_mode > j) & np.isnan(mode_switch[:, j])
            mode_switch[crossed, j] = t
        mode = new_mode
        d = disturbance(t, x, mode)
        u_des = desired(t, x)
        if sup is not None:
            u, ov = sup.decide_batch(est_to_sup[e], x, u_des)
            u = np.asarray(u, dtype=float)
            ov = np.asarray(ov, dtype=bool)
        else:
            u, ov = u_des, np.zeros(n, dtype=bool)
        accel2 = beta[mode] + d
        p1, v1 = _advance(loop.agent1, x[:, 0], x[:, 1], u, dt)
        p2, v2 = _advance(loop.agent2, x[:, 2], x[:, 3], accel2, dt)
        x_next = np.stack([p1, v1, p2, v2], axis=1).astype(float)

        hit = step_collision(loop, x, x_next, u, accel2)
        first = hit & ~collision
        collision_time[first] = t
        collision |= hit
        overrides += ov
        if rec:
            modes_rec[:, k] = mode
            ud_rec[:, k] = u_des
            ua_rec[:, k] = u
            ov_rec[:, k] = ov
            d_rec[:, k] = d
        x = x_next
        np.minimum(min_sep, separation(loop, x), out=min_sep)

    e = observe(steps)
    min_sep = np.where(collision, np.minimum(min_sep, 0.0), min_sep)
    result = SimulationResult(
        dt=dt,
        steps=steps,
        seed=int(scenario.seed),
        supervised=sup is not None,
        mode_names=tuple(loop.modes),
        estimate_names=est_names,
        time=np.arange(steps + 1) * dt,
        collision=collision,
        collision_time=collision_time,
        min_separation=min_sep,
        overrides=overrides,
        estimate_switch_times=est_switch,
        mode_switch_times=mode_switch,
        initial_in_capture=initial_in,
        final_state=x.copy(),
        extra={
            "conflict1": tuple(loop.conflict1),
            "conflict2": tuple(loop.conflict2),
            "u_bounds": tuple(loop.u_bounds),
            "estimate_sets": tuple(est.modes),
        },
    )
    if rec:
        states[:, steps] = x
        est_rec[:, steps] = e
        cap_rec[:, steps] = membership(e)
        beta_rec[:, steps] = rule.beta
        result.states, result.modes, result.estimates = states, modes_rec, est_rec
        result.in_capture, result.beta = cap_rec, beta_rec
        result.u_desired, result.u_applied, result.overridden = ud_rec, ua_rec, ov_rec
        result.disturbance = d_rec
    return result


def _estimate_name(q: frozenset[str] | Sequence[str]) -> str:
    return "{" + ",".join(sorted(q)) + "}"
