"""The closed loop, batch first: one loop for every scene (:func:`simulate_scene`).

N episodes run in lockstep (N = 1 is the scalar case); every per-step operation is a NumPy call
on arrays of length N, so the Python work per step does not grow with N. :func:`simulate_scene`
runs a :class:`hmhs.scene.Scene` of any number of agents; :func:`simulate` is the two-vehicle
form of the same loop (``TwoVehicleLoop`` -> a scene with one agent, :func:`two_vehicle_scene`,
run by :func:`simulate_scene`; the result in the two-vehicle :class:`SimulationResult`).

One sampling period [t_k, t_k+1], t_k = k dt, of the loop (Sec. VIII, Fig. 3; two vehicles):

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

import dataclasses
import math
from collections.abc import Callable, Mapping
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
    measurement : hmhs.measurement.ErrorSetting, optional
        Noisy, delayed sensing (docs/noise.md): the supervised loop decides for every state
        consistent with the readings (``hmhs.supervisor.robust.SceneMeasuredController``); the
        ``rule_factory`` must build rules that allow for the speed error (or not, for
        ``robust=False``).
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
    measurement: Any = None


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
    disturbance_bound : float, optional
        The real bound of ``|d|`` (default: the loop's ``d_bar``); larger is the negative control
        "vehicle 2 outside the model" (the supervisor and the estimator assume ``d_bar``).
    """

    initial_state: Any
    switch_times: Any = (math.inf, math.inf)
    duration: float = 60.0
    desired_input: InputPolicy = 0.0
    disturbance: DisturbancePolicy = "uniform"
    seed: int = 0
    episodes: int | None = None
    disturbance_bound: float | None = None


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
    sensing: dict | None = None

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


def step_collision(
    loop: TwoVehicleLoop,
    x0: np.ndarray,
    x1: np.ndarray,
    u: np.ndarray,
    accel2: np.ndarray,
) -> np.ndarray:
    """Whether both vehicles are in their conflict intervals at a common time of one step
    (:func:`zone_hits` for the two-vehicle loop: ``x0``, ``x1`` (N, 4) states at the start and
    end of the step, ``u`` vehicle 1's input, ``accel2`` vehicle 2's acceleration); (N,) bool."""
    return zone_hits(float(loop.dt), loop.agent1, loop.agent2, loop.conflict1, loop.conflict2,
                     x0[:, :2], x1[:, 0], x0[:, 2:4], x1[:, 2], u, accel2)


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


@dataclass(frozen=True)
class _FactoryDetection:
    """Detection spec of a two-vehicle loop: the loop's own ``rule_factory``."""

    factory: Callable[[], Any]

    def build(self, scene: Any, agent: int) -> Any:
        return self.factory()


class _IndexedSupervisor:
    """The two-vehicle loop's supervisor (indexed by its own estimate order) as a scene decider."""

    def __init__(self, sup: Any, est_to_sup: np.ndarray) -> None:
        self.sup = sup
        self.est_to_sup = est_to_sup

    def decide_batch(self, e: np.ndarray, states: np.ndarray, u_desired: np.ndarray):
        return self.sup.decide_batch(self.est_to_sup[np.asarray(e)[:, 0]], states, u_desired)


def two_vehicle_scene(loop: TwoVehicleLoop) -> Any:
    """The :class:`hmhs.scene.Scene` (N = 1, plan family ``"constant"``: Prop. 15) of a
    two-vehicle loop: vehicle 1 is the ego, vehicle 2 the agent ``"vehicle2"`` with the loop's
    mode chain, estimator and detection rule (``rule_factory``); with ``loop.measurement`` the
    scene's measurement model and the envelope come from it."""
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, Scene

    est = loop.estimator
    chain = tuple(loop.modes)
    probe_rule = loop.rule_factory()
    window = float(getattr(probe_rule, "window", loop.dt))
    setting = loop.measurement
    agent = Agent(
        name="vehicle2", dynamics=loop.agent2,
        modes=tuple(Mode(q, float(b)) for q, b in zip(chain, loop.beta, strict=True)),
        d_bar=float(loop.d_bar), zones=(ConflictZone(ego=loop.conflict1, agent=loop.conflict2),),
        transitions=tuple((a, "sigma", b) for a, b in zip(chain, chain[1:], strict=False)),
        initial_modes=frozenset(chain),
        estimator=EstimatorSpec(modes=est.modes, events=est.events, transitions=est.transitions,
                                initial=est.initial, names=loop.estimate_names),
        detection=_FactoryDetection(loop.rule_factory),
        envelope=None if setting is None else setting.envelope,
    )
    return Scene(ego=loop.agent1, u_bounds=tuple(loop.u_bounds), agents=(agent,), dt=float(loop.dt),
                 window=window, family="constant", name="two-vehicle",
                 measurement=None if setting is None else setting.model)


def simulate(loop: TwoVehicleLoop, scenario: Scenario, *, record: bool = True) -> SimulationResult:
    """Run ``scenario`` on ``loop`` (N episodes in lockstep): the scene loop with one agent.

    The loop is :func:`two_vehicle_scene` run by :func:`simulate_scene` (the one closed loop);
    its supervisor decides (indexed by the loop's estimates), and with ``loop.measurement`` the
    scene's measured loop decides instead (the loop's game with Lemma 1 bounds, Prop. 15, robust
    over the consistent box). The result is the two-vehicle :class:`SimulationResult`.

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
    for col, agent in ((1, loop.agent1), (3, loop.agent2)):
        _check_range(
            x[:, col], float(agent.vmin), float(agent.vmax), f"initial_state[:, {col}] (speed)"
        )
    dist = scenario.disturbance
    if isinstance(dist, str) and dist not in ("uniform", "bang-bang"):
        raise field_error(
            ConfigError, "disturbance", "must be 'uniform', 'bang-bang', a number or a callable", dist
        )

    bound = float(loop.d_bar if scenario.disturbance_bound is None else scenario.disturbance_bound)

    def disturbance(t: float, xs: np.ndarray, mode: np.ndarray) -> np.ndarray:
        d = _as_batch(dist(t, xs, mode[:, 0].copy()) if callable(dist) else dist, n, "disturbance")
        _check_range(d, -bound, bound, "disturbance")
        return np.clip(d, -bound, bound)[:, None]

    def switches(t: float, xs: np.ndarray, mode: np.ndarray) -> np.ndarray:
        jumps = _as_batch(switch_cb(t, xs, mode[:, 0].copy()), n, "switch_times(...)")
        if np.any(jumps < 0) or np.any(jumps != np.round(jumps)):
            raise field_error(ConfigError, "switch_times(...)", "must return nonnegative integers")
        return np.minimum(mode + jumps.astype(np.int64)[:, None], n_modes - 1)

    scene = two_vehicle_scene(loop)
    sup = loop.supervisor
    wrap = None
    if sup is not None and loop.measurement is None:
        index = {q: i for i, q in enumerate(sup.estimates)}
        adapter = _IndexedSupervisor(sup, np.array([index[q] for q in loop.estimator.modes],
                                                   dtype=np.int64))

        def wrap(decider: Any) -> Any:
            return adapter

    errors = loop.measurement if sup is not None else None
    if errors is not None and errors.period is None:
        # adversarial errors: a square wave over twice the rule's window (a per-step rule: 2)
        rule = loop.rule_factory()
        steps_w = getattr(rule, "window_steps", None)
        period = max(2 * int(steps_w), 2) if steps_w is not None else 2
        errors = dataclasses.replace(errors, period=period)
    sl = scene.closed_loop(supervised=sup is not None, wrap=wrap, errors=errors)
    sc = SceneScenario(
        initial_state=x, switch_times=switches if switch_cb is not None else [sw],
        duration=scenario.duration, desired_input=scenario.desired_input,
        disturbance=disturbance if not isinstance(dist, str) else dist, seed=scenario.seed,
        episodes=n, disturbance_bound=scenario.disturbance_bound,
    )
    r = simulate_scene(sl, sc, record=record)
    result = SimulationResult(
        dt=dt, steps=r.steps, seed=r.seed, supervised=sup is not None,
        mode_names=tuple(loop.modes), estimate_names=scene.estimate_names[0], time=r.time,
        collision=r.collision, collision_time=r.collision_time, min_separation=r.min_separation,
        overrides=r.overrides, estimate_switch_times=r.estimate_switch_times[0],
        mode_switch_times=r.mode_switch_times[0], initial_in_capture=r.initial_in_capture,
        final_state=r.final_state,
        extra={"conflict1": tuple(loop.conflict1), "conflict2": tuple(loop.conflict2),
               "u_bounds": tuple(loop.u_bounds), "estimate_sets": tuple(loop.estimator.modes)},
        sensing=r.sensing,
    )
    if record:
        result.states, result.modes = r.states, r.modes[:, :, 0].astype(np.int8)
        result.estimates, result.in_capture = r.estimates[:, :, 0], r.in_capture
        result.beta, result.disturbance = r.beta[:, :, 0], r.disturbance[:, :, 0]
        result.u_desired, result.u_applied, result.overridden = r.u_desired, r.u_applied, r.overridden
    return result


# ================================================================================================
# N-agent closed loop of a scene (hmhs.scene.Scene)
# ================================================================================================


@dataclass(frozen=True)
class SceneScenario:
    """What happens in a run of a scene: initial states, hidden drivers, the controlled driver.

    Parameters
    ----------
    initial_state : array-like (2N+2,) or (n, 2N+2)
        ``(p0, v0, p1, v1, ...)`` at t = 0; speeds within each vehicle's bounds.
    switch_times : None, sequence or callable
        None: no mode switches. A sequence with one entry per agent: the times of its switches
        along its declared mode order (each consecutive pair must be one transition of the
        agent), shape (K_i − 1,) or (n, K_i − 1), ``inf`` = never, nondecreasing; a switch takes
        effect at the first sample ``t_k >= t``. A callable ``(t, states (n, 2N+2), modes (n, N))
        -> modes (n, N)`` returns the new mode indices at ``t_k`` (feedback-timed, adversarial);
        each must be reachable from the current mode (Def. 5).
    initial_modes : array-like (N,) or (n, N) of int, optional
        Mode indices at t = 0 (default: each agent's first mode); must lie in ``q̄o``.
    duration : float
        Simulated time; ``round(duration / dt)`` steps.
    desired_input : float or callable
        The controlled vehicle's driver: a constant or ``(t, states) -> (n,)``.
    disturbance : "uniform", "bang-bang", float or callable
        Per step, episode and agent: uniform on ``[−d̄_i, d̄_i]``, ``±d̄_i`` with probability 1/2,
        a constant, or ``(t, states, modes) -> (n, N)``; held over the step.
    seed : int
        Seed of the generator of the random disturbances.
    episodes : int, optional
        Number of episodes when the inputs are single.
    disturbance_bound : float or sequence of float, optional
        The real bound of ``|d|`` per agent (default: each agent's model ``d̄``). Larger than
        ``d̄`` is the negative control "agents outside the model": the plant draws and accepts
        disturbances up to it while the supervisor and the estimators assume ``d̄``.
    """

    initial_state: Any
    switch_times: Any = None
    initial_modes: Any = None
    duration: float = 60.0
    desired_input: InputPolicy = 0.0
    disturbance: Any = "uniform"
    seed: int = 0
    episodes: int | None = None
    disturbance_bound: Any = None


@dataclass
class SceneResult:
    """Recorded closed-loop runs of a scene (n episodes, S steps, N agents, Z zones).

    Attributes
    ----------
    time : (S+1,). states : (n, S+1, 2N+2). modes : (n, S, N) mode index of each agent during
    [t_k, t_k+1). estimates : (n, S+1, N) estimator-mode index of each agent after observing
    x(t_k). in_capture : (n, S+1) true x(t_k) in the capture set of the joint estimate.
    windows : (n, S+1, Z, 2) each zone's agent window (t_in, t_out) from the true state and the
    estimate (Lemma 1 bands; s from t_k). beta : (n, S+1, N) the moving-average acceleration of
    the rules (NaN when none). u_desired, u_applied, overridden : (n, S). disturbance :
    (n, S, N). collision : (n,) exact between samples; collision_zone : (n,) first colliding
    zone (-1 none); collision_time : (n,) start of the first colliding step (NaN none).
    min_separation : (n,) min over zones and samples of max(d_ego, d_agent) (capped at 0 after a
    collision). estimate_switch_times : per agent (n, M_i) first time each estimate is held.
    mode_switch_times : per agent (n, K_i − 1) first time the agent is at or beyond each mode of
    its declared order. initial_in_capture : (n,). final_state : (n, 2N+2).
    sensing : dict or None
        With a measurement model or an envelope (``Scene.measured``): ``model``,
        ``error_policy``, ``error_seed``, ``robust``, and per episode ``initial_infeasible``
        (n,) (the first box admits no input: outside the safety claim), ``infeasible`` (n,)
        (some step's box admitted none), and per episode and agent ``flagged`` (n, N) (left the
        model: monitor or inconsistent box), ``inconsistent`` (n, N), ``violation_count``
        (n, N) (steps failing a monitor test), ``first_violation_time`` (n, N) (NaN none);
        ``violations``: every failed test ``{"agent", "episode", "time", "test"}`` (capped).
    """

    dt: float
    steps: int
    seed: int
    supervised: bool
    agent_names: tuple[str, ...]
    mode_names: tuple[tuple[str, ...], ...]
    estimate_names: tuple[tuple[str, ...], ...]
    zones: tuple[tuple[int, tuple[float, float], tuple[float, float]], ...]
    time: np.ndarray
    collision: np.ndarray
    collision_zone: np.ndarray
    collision_time: np.ndarray
    min_separation: np.ndarray
    overrides: np.ndarray
    estimate_switch_times: tuple[np.ndarray, ...]
    mode_switch_times: tuple[np.ndarray, ...]
    initial_in_capture: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None = None
    modes: np.ndarray | None = None
    estimates: np.ndarray | None = None
    in_capture: np.ndarray | None = None
    windows: np.ndarray | None = None
    beta: np.ndarray | None = None
    u_desired: np.ndarray | None = None
    u_applied: np.ndarray | None = None
    overridden: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    sensing: dict | None = None

    @property
    def episodes(self) -> int:
        return int(self.collision.shape[0])

    def conflict_times(self, episode: int = 0) -> list[dict[str, list[float | None]]]:
        """Per zone: first sample instants at which the ego / the agent is at or after its
        interval's start and strictly after its end."""
        if self.states is None:
            raise field_error(ConfigError, "result", "must be recorded (record=True)")
        out = []
        for i, ego, other in self.zones:
            d: dict[str, list[float | None]] = {}
            for who, col, (lo, hi) in (("ego", 0, ego), (self.agent_names[i], 2 + 2 * i, other)):
                p = self.states[episode, :, col]
                times: list[float | None] = []
                for k in (np.flatnonzero(p >= lo), np.flatnonzero(p > hi)):
                    times.append(round(float(self.time[k[0]]), 9) if k.size else None)
                d[who] = times
            out.append(d)
        return out

    def sensing_summary(self) -> dict[str, Any] | None:
        """JSON-ready account of the measured loop (None without one): the setting, how many
        episodes were initially infeasible, and per agent the model violations (episodes
        flagged, failed steps, first time; with one episode its failed tests)."""
        s = self.sensing
        if s is None:
            return None
        out: dict[str, Any] = {**s["model"], "error_policy": s["error_policy"],
                               "error_seed": s["error_seed"], "robust": s["robust"],
                               "envelopes": s["envelopes"],
                               "initially_infeasible": int(np.sum(s["initial_infeasible"])),
                               "infeasible_steps_seen": int(np.sum(s["infeasible"]))}
        agents = {}
        for i, name in enumerate(self.agent_names):
            first = s["first_violation_time"][:, i]
            hit = np.isfinite(first)
            agents[name] = {"flagged": int(np.sum(s["flagged"][:, i])),
                            "violation_steps": int(np.sum(s["violation_count"][:, i])),
                            "first_violation_time": round(float(np.min(first[hit])), 9)
                            if hit.any() else None}
            if self.episodes == 1:
                agents[name]["violations"] = [
                    {"time": v["time"], "test": v["test"]}
                    for v in s["violations"] if v["agent"] == i][:50]
        out["model_violations"] = agents
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary. N = 1: the keys and values of ``SimulationResult.summary`` of the
        two-vehicle loop (``vehicle1``/``vehicle2`` conflict times); N >= 2: per agent under
        ``"agents"``."""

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

        def est_times(i: int) -> dict[str, Any]:
            st = self.estimate_switch_times[i]
            if self.episodes == 1:
                return {name: t_or_none(st[0, j]) for j, name in enumerate(self.estimate_names[i])}
            reached = np.isfinite(st)
            return {
                name: {
                    "fraction_reached": float(np.mean(reached[:, j])),
                    "median": t_or_none(np.median(st[reached[:, j], j]))
                    if np.any(reached[:, j]) else None,
                }
                for j, name in enumerate(self.estimate_names[i])
            }

        def mode_times(i: int) -> dict[str, float | None]:
            names = self.mode_names[i]
            return {f"{a}->{b}": t_or_none(self.mode_switch_times[i][0, j])
                    for j, (a, b) in enumerate(zip(names, names[1:], strict=False))}

        single = len(self.agent_names) == 1
        if self.episodes == 1:
            out["collision_time"] = t_or_none(self.collision_time[0])
        if single:
            out["estimate_switch_times"] = est_times(0)
            if self.episodes == 1:
                out["mode_switch_times"] = mode_times(0)
        else:
            out["agents"] = {}
            for i, name in enumerate(self.agent_names):
                entry: dict[str, Any] = {"estimate_switch_times": est_times(i)}
                if self.episodes == 1:
                    entry["mode_switch_times"] = mode_times(i)
                out["agents"][name] = entry
        if self.sensing is not None:
            out["sensing"] = self.sensing_summary()
        if self.episodes == 1:
            out["final_state"] = [float(v) for v in self.final_state[0]]
            if self.states is not None:
                ct = self.conflict_times()
                if single:
                    out["conflict_times"] = {"vehicle1": ct[0]["ego"],
                                             "vehicle2": ct[0][self.agent_names[0]]}
                else:
                    out["conflict_times"] = ct
        return out


def _sensing_record(loop: Any, ctl: Any) -> dict[str, Any]:
    """What the measured loop records (``SceneResult.sensing``)."""
    na = ctl.n_agents
    n = ctl.batch
    mons = ctl.monitors
    count = np.stack([m.count for m in mons], axis=1) if mons else np.zeros((n, na), dtype=np.int64)
    first = np.stack([m.first_time for m in mons], axis=1) if mons else np.full((n, na), np.nan)
    return {
        "model": ctl.model.to_dict(), "error_policy": loop.error_policy,
        "error_seed": int(loop.error_seed), "robust": bool(loop.robust),
        "envelopes": [None if e is None else list(e) for e in ctl.envelopes],
        "initial_infeasible": ctl.initial_infeasible.copy(), "infeasible": ctl.infeasible.copy(),
        "flagged": ctl.flagged(), "inconsistent": ctl.inconsistent.copy(),
        "ego_inconsistent": ctl.ego_inconsistent.copy(),
        "violation_count": count, "first_violation_time": first, "violations": ctl.violations(),
    }


def _chain_switches(agent: Any, value: Any, n: int, i: int) -> np.ndarray:
    """Switch times of agent ``i`` along its declared mode order: (n, K-1) array."""
    names = agent.mode_names
    k = len(names)
    step = {(s, t) for s, _, t in agent.transitions}
    for a, b in zip(names, names[1:], strict=False):
        if (a, b) not in step:
            raise field_error(ConfigError, f"switch_times[{i}]",
                              f"needs {agent.name}'s modes in a chain: no transition {a} -> {b}")
    sw = np.asarray(value, dtype=float)
    if sw.ndim == 1:
        sw = sw[None, :]
    if sw.ndim != 2 or sw.shape[1] != k - 1 or sw.shape[0] not in (1, n):
        raise field_error(ConfigError, f"switch_times[{i}]",
                          f"must have shape ({k - 1},) or ({n}, {k - 1})", sw.shape)
    if np.any(np.isnan(sw)) or np.any(sw < 0) or np.any(sw[:, 1:] < sw[:, :-1]):
        raise field_error(ConfigError, f"switch_times[{i}]", "must be >= 0 and nondecreasing",
                          sw.tolist())
    return np.array(np.broadcast_to(sw, (n, k - 1)), dtype=float)


def simulate_scene(loop: Any, scenario: SceneScenario, *, record: bool = True) -> SceneResult:
    """Run ``scenario`` on a scene's closed loop (n episodes in lockstep, N agents).

    One step [t_k, t_k+1] (as :func:`simulate`, for N agents): the loop's ``observe`` gives the
    measured states; every agent's detection rule updates its estimate (product estimator,
    docs/scene.md); the supervisor returns the applied input from the joint estimate and the
    measured state; each agent's hidden mode switches (scenario) and its disturbance is drawn and
    held; every vehicle advances exactly (``hmhs.kinematics.advance``); a collision in any zone
    is detected exactly between samples (closed-form occupancy windows of the step).

    Parameters
    ----------
    loop : SceneLoop or Scene
        A scene is run with its default loop (supervised, with estimation).
    scenario : SceneScenario
    record : bool
        Keep the per-step arrays.

    Returns
    -------
    SceneResult
    """
    from hmhs.estimator import OnlineEstimate
    from hmhs.kinematics import advance
    from hmhs.scene import Scene, SceneLoop

    if isinstance(loop, Scene):
        loop = loop.closed_loop()
    if not isinstance(loop, SceneLoop):
        raise field_error(ConfigError, "loop", "must be a SceneLoop or a Scene", type(loop).__name__)
    if not isinstance(scenario, SceneScenario):
        raise field_error(ConfigError, "scenario", "must be a SceneScenario",
                          type(scenario).__name__)
    scene = loop.scene
    agents = scene.agents
    na = len(agents)
    dim = scene.state_dim
    dt = float(scene.dt)
    if not (isinstance(scenario.duration, (int, float)) and math.isfinite(scenario.duration)):
        raise field_error(ConfigError, "duration", "must be a finite number", scenario.duration)
    steps = round(scenario.duration / dt)
    if steps < 1:
        raise field_error(ConfigError, "duration", f"must be >= dt = {dt}", scenario.duration)

    x0 = np.asarray(scenario.initial_state, dtype=float)
    if x0.ndim == 1:
        x0 = x0[None, :]
    if x0.ndim != 2 or x0.shape[1] != dim:
        raise field_error(StateError, "initial_state", f"must have shape ({dim},) or (n, {dim})",
                          x0.shape)
    sizes = {x0.shape[0]}
    sw_spec = scenario.switch_times
    switch_cb = sw_spec if callable(sw_spec) else None
    if sw_spec is not None and switch_cb is None:
        if isinstance(sw_spec, (str, bytes)) or len(sw_spec) != na:
            raise field_error(ConfigError, "switch_times", f"must hold one entry per agent ({na})")
        for s in sw_spec:
            a = np.asarray(s, dtype=float)
            if a.ndim == 2:
                sizes.add(a.shape[0])
    n = max(sizes) if scenario.episodes is None else int(scenario.episodes)
    if n < 1:
        raise field_error(ConfigError, "episodes", "must be >= 1", scenario.episodes)
    if not sizes <= {1, n}:
        raise field_error(ConfigError, "initial_state", "batch sizes of the inputs differ")
    x = np.array(np.broadcast_to(x0, (n, dim)), dtype=float)
    if not np.all(np.isfinite(x)):
        raise field_error(StateError, "initial_state", "must be finite")
    dyns = [scene.ego] + [a.dynamics for a in agents]
    for j, dyn in enumerate(dyns):
        _check_range(x[:, 2 * j + 1], float(dyn.vmin), float(dyn.vmax),
                     f"initial_state[:, {2 * j + 1}] (speed)")

    # hidden modes
    n_modes = [len(a.modes) for a in agents]
    reach = []
    for a, sys_ in zip(agents, scene.systems, strict=True):
        names = a.mode_names
        reach.append(np.array([[t in sys_.reach({s}) for t in names] for s in names]))
    mode = np.zeros((n, na), dtype=np.int64)
    if scenario.initial_modes is not None:
        m0 = np.asarray(scenario.initial_modes)
        if m0.ndim == 1:
            m0 = m0[None, :]
        if m0.ndim != 2 or m0.shape[1] != na or m0.shape[0] not in (1, n) or not np.issubdtype(
            m0.dtype, np.integer
        ):
            raise field_error(ConfigError, "initial_modes",
                              f"must be integers of shape ({na},) or ({n}, {na})", m0.shape)
        mode[:] = m0
    for i, (a, sys_) in enumerate(zip(agents, scene.systems, strict=True)):
        if np.any(mode[:, i] < 0) or np.any(mode[:, i] >= n_modes[i]):
            raise field_error(ConfigError, f"initial_modes[:, {i}]",
                              f"must be in [0, {n_modes[i] - 1}]")
        allowed = np.array([q in sys_.initial_modes for q in a.mode_names])
        if not np.all(allowed[mode[:, i]]):
            raise field_error(ConfigError, f"initial_modes[:, {i}]",
                              f"must lie in {a.name}'s initial modes {sorted(sys_.initial_modes)}")
    k_sw: list[np.ndarray] | None = None
    if sw_spec is not None and switch_cb is None:
        k_sw = []
        for i, (a, s) in enumerate(zip(agents, sw_spec, strict=True)):
            sw = _chain_switches(a, s, n, i)
            with np.errstate(invalid="ignore"):
                k_sw.append(np.where(
                    np.isfinite(sw),
                    np.ceil(sw / dt - tolerances.guard(steps, atol=tolerances.TIME_ATOL)),
                    steps + 1,
                ).astype(np.int64))
    betas = [np.array([m.beta for m in a.modes]) for a in agents]
    dbar = np.array([a.d_bar for a in agents])
    if scenario.disturbance_bound is not None:
        db = np.asarray(scenario.disturbance_bound, dtype=float).reshape(-1)
        db = np.full(na, db[0]) if db.size == 1 else db
        if db.shape != (na,) or not np.all(np.isfinite(db)) or np.any(db < dbar):
            raise field_error(ConfigError, "disturbance_bound",
                              f"must be finite, one number or {na}, each >= the agent's d_bar",
                              scenario.disturbance_bound)
        dbar = db
    u_lo, u_hi = scene.u_bounds

    rng = np.random.default_rng(scenario.seed)
    dist = scenario.disturbance
    if isinstance(dist, str) and dist not in ("uniform", "bang-bang"):
        raise field_error(
            ConfigError, "disturbance", "must be 'uniform', 'bang-bang', a number or a callable", dist
        )

    def disturbance(t: float, xs: np.ndarray, md: np.ndarray) -> np.ndarray:
        if dist == "uniform":
            # lo + (hi − lo) U: the draws of Generator.uniform, one stream for every agent
            return -dbar + (2.0 * dbar) * rng.random((n, na))
        if dist == "bang-bang":
            return np.where(rng.random((n, na)) < 0.5, -dbar, dbar)
        raw = dist(t, xs, md) if callable(dist) else dist
        d = np.asarray(raw, dtype=float)
        if d.ndim <= 1 and na == 1:
            d = _as_batch(d, n, "disturbance")[:, None]
        d = np.array(np.broadcast_to(d, (n, na)), dtype=float) if d.ndim <= 2 else d
        if d.shape != (n, na) or not np.all(np.isfinite(d)):
            raise field_error(StateError, "disturbance", f"must be finite, shape ({n}, {na})",
                              d.shape)
        for i in range(na):
            _check_range(d[:, i], -dbar[i], dbar[i], f"disturbance[:, {i}]")
        return np.clip(d, -dbar, dbar)

    def desired(t: float, xs: np.ndarray) -> np.ndarray:
        des = scenario.desired_input
        u = _as_batch(des(t, xs) if callable(des) else des, n, "desired_input")
        _check_range(u, u_lo, u_hi, "desired_input")
        return np.clip(u, u_lo, u_hi)

    observe_fn = loop.observe

    def measured(k: int, xs: np.ndarray) -> np.ndarray:
        if observe_fn is None:
            return xs
        xm = np.asarray(observe_fn(k, xs.copy()), dtype=float)
        if xm.shape != (n, dim) or not np.all(np.isfinite(xm)):
            raise field_error(StateError, "observe(...)", f"must return finite ({n}, {dim})",
                              xm.shape)
        return xm

    from hmhs.detection import SilentRule

    sup = loop.supervisor()
    core = scene.supervisor()  # capture sets and windows of the full scene
    ctl = sensor = None
    if loop.measured:
        if observe_fn is not None:
            raise field_error(ConfigError, "observe", "cannot be combined with a measurement model")
        # sensing, consistent-state filter, monitors and actuation queue (docs/noise.md)
        ctl = loop.measured_controller()
        ctl.reset(n)
        sensor = loop.sensor(n)
        sup = ctl
    if loop.wrap is not None:
        sup = loop.wrap(sup)
    rule_scene = loop.rule_scene()
    rules = [rule_scene.detection_rule(i) if loop.estimation else SilentRule() for i in range(na)]
    online = [OnlineEstimate(est, rule, batch=n)
              for est, rule in zip(scene.estimators, rules, strict=True)]
    zones = scene.zones
    nz = len(zones)

    rec = record
    if rec:
        states = np.empty((n, steps + 1, dim))
        modes_rec = np.empty((n, steps, na), dtype=np.int16)
        est_rec = np.empty((n, steps + 1, na), dtype=np.int16)
        cap_rec = np.zeros((n, steps + 1), dtype=bool)
        win_rec = np.empty((n, steps + 1, nz, 2))
        beta_rec = np.full((n, steps + 1, na), np.nan)
        ud_rec = np.empty((n, steps))
        ua_rec = np.empty((n, steps))
        ov_rec = np.zeros((n, steps), dtype=bool)
        d_rec = np.empty((n, steps, na))

    collision = np.zeros(n, dtype=bool)
    collision_zone = np.full(n, -1, dtype=np.int64)
    collision_time = np.full(n, np.nan)
    overrides = np.zeros(n, dtype=np.int64)
    est_switch = [np.full((n, len(e.modes)), np.nan) for e in scene.estimators]
    mode_switch = [np.full((n, m - 1), np.nan) for m in n_modes]
    rows = np.arange(n)

    def separation(xs: np.ndarray) -> np.ndarray:
        s = np.full(n, np.inf)
        for i, z in zones:
            d0 = np.maximum(z.ego[0] - xs[:, 0], xs[:, 0] - z.ego[1])
            p = xs[:, 2 + 2 * i]
            di = np.maximum(z.agent[0] - p, p - z.agent[1])
            np.minimum(s, np.maximum(d0, di), out=s)
        return s

    min_sep = separation(x)

    def observe(k: int, xs: np.ndarray) -> np.ndarray:
        e = np.empty((n, na), dtype=np.int64)
        if ctl is not None:
            ctl.observe(sensor.observe(xs), sensor.time_index)
            xm = xs  # the controller decides from its box; the probes see the true state
        else:
            xm = measured(k, xs)
        for i, o in enumerate(online):
            if ctl is None:
                e[:, i] = o.update(xm[:, 3 + 2 * i])
            elif ctl.fresh:  # while the first reading is in flight it is seen once
                e[:, i] = o.update(ctl.rule_input(i))
            else:
                e[:, i] = o.indices
            fresh = np.isnan(est_switch[i][rows, e[:, i]])
            est_switch[i][np.flatnonzero(fresh), e[fresh, i]] = k * dt
        return e, xm

    def membership(e: np.ndarray, xs: np.ndarray) -> np.ndarray:
        inside = np.zeros(n, dtype=bool)
        combos, inv = np.unique(e, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        for c, combo in enumerate(combos):
            m = inv == c
            est = tuple(scene.estimators[i].modes[combo[i]] for i in range(na))
            inside[m] = np.asarray(core.capture_set(est).contains(xs[m]), dtype=bool)
        return inside

    def record_beta(k: int) -> None:
        for i, r in enumerate(rules):
            b = getattr(r, "beta", None)
            if b is not None and np.shape(b) == (n,):
                beta_rec[:, k, i] = b

    initial_in = np.zeros(n, dtype=bool)
    for k in range(steps):
        t = k * dt
        e, xm = observe(k, x)
        if k == 0:
            initial_in = membership(e, x)
        if rec:
            states[:, k] = x
            est_rec[:, k] = e
            cap_rec[:, k] = initial_in if k == 0 else membership(e, x)
            ti, to = core.windows_batch(e, x)
            win_rec[:, k, :, 0], win_rec[:, k, :, 1] = ti, to
            record_beta(k)

        if k_sw is not None:
            new_mode = np.stack([np.sum(k >= k_sw[i], axis=1) for i in range(na)], axis=1)
        elif switch_cb is not None:
            new_mode = np.asarray(switch_cb(t, x.copy(), mode.copy()))
            if new_mode.ndim == 1 and na == 1:
                new_mode = new_mode[:, None]
            if new_mode.shape != (n, na) or not np.issubdtype(new_mode.dtype, np.integer):
                raise field_error(ConfigError, "switch_times(...)",
                                  f"must return integer mode indices of shape ({n}, {na})",
                                  new_mode.shape)
            for i in range(na):
                if np.any(new_mode[:, i] < 0) or np.any(new_mode[:, i] >= n_modes[i]) or not np.all(
                    reach[i][mode[:, i], new_mode[:, i]]
                ):
                    raise field_error(ConfigError, f"switch_times(...)[:, {i}]",
                                      f"must be modes reachable from the current ones (Def. 5) "
                                      f"of {agents[i].name}")
            new_mode = new_mode.astype(np.int64)
        else:
            new_mode = mode
        for i in range(na):
            for j in range(n_modes[i] - 1):
                crossed = (new_mode[:, i] > j) & np.isnan(mode_switch[i][:, j])
                mode_switch[i][crossed, j] = t
        mode = new_mode
        d = disturbance(t, x, mode)
        u_des = desired(t, x)
        if sup is not None:
            u, ov = sup.decide_batch(e, xm, u_des)
            u = np.asarray(u, dtype=float)
            ov = np.asarray(ov, dtype=bool)
        else:
            u, ov = u_des, np.zeros(n, dtype=bool)
        x_next = np.empty_like(x)
        x_next[:, 0], x_next[:, 1] = advance(scene.ego, x[:, 0], x[:, 1], np.array(u, dtype=float),
                                             np.full(n, dt))
        acc = np.empty((n, na))
        for i, a in enumerate(agents):
            acc[:, i] = betas[i][mode[:, i]] + d[:, i]
            x_next[:, 2 + 2 * i], x_next[:, 3 + 2 * i] = advance(
                a.dynamics, x[:, 2 + 2 * i], x[:, 3 + 2 * i], acc[:, i], np.full(n, dt))

        for zi, (i, z) in enumerate(zones):
            pa = 2 + 2 * i
            hit = zone_hits(dt, scene.ego, agents[i].dynamics, z.ego, z.agent, x[:, :2],
                            x_next[:, 0], x[:, pa:pa + 2], x_next[:, pa], u, acc[:, i])
            first = hit & ~collision
            collision_time[first] = t
            collision_zone[first] = zi
            collision |= hit
        overrides += ov
        if rec:
            modes_rec[:, k] = mode
            ud_rec[:, k] = u_des
            ua_rec[:, k] = u
            ov_rec[:, k] = ov
            d_rec[:, k] = d
        x = x_next
        np.minimum(min_sep, separation(x), out=min_sep)

    e, _ = observe(steps, x)
    min_sep = np.where(collision, np.minimum(min_sep, 0.0), min_sep)
    result = SceneResult(
        dt=dt, steps=steps, seed=int(scenario.seed), supervised=loop.supervised,
        agent_names=tuple(a.name for a in agents),
        mode_names=tuple(a.mode_names for a in agents),
        estimate_names=scene.estimate_names,
        zones=tuple((i, z.ego, z.agent) for i, z in zones),
        time=np.arange(steps + 1) * dt,
        collision=collision, collision_zone=collision_zone, collision_time=collision_time,
        min_separation=min_sep, overrides=overrides,
        estimate_switch_times=tuple(est_switch), mode_switch_times=tuple(mode_switch),
        initial_in_capture=initial_in, final_state=x.copy(),
        extra={"u_bounds": tuple(scene.u_bounds),
               "estimate_sets": tuple(tuple(est.modes) for est in scene.estimators),
               "ignore_agents": tuple(loop.ignore_agents)},
    )
    if ctl is not None:
        result.sensing = _sensing_record(loop, ctl)
    # per agent: the rule found the readings inconsistent with every mode (set membership)
    result.extra["rule_inconsistent"] = np.stack(
        [np.asarray(getattr(r, "inconsistent", np.zeros(n, dtype=bool)), dtype=bool).reshape(n)
         if np.size(getattr(r, "inconsistent", ())) == n else np.zeros(n, dtype=bool)
         for r in rules], axis=1)
    if rec:
        states[:, steps] = x
        est_rec[:, steps] = e
        cap_rec[:, steps] = membership(e, x)
        ti, to = core.windows_batch(e, x)
        win_rec[:, steps, :, 0], win_rec[:, steps, :, 1] = ti, to
        record_beta(steps)
        result.states, result.modes, result.estimates = states, modes_rec, est_rec
        result.in_capture, result.windows, result.beta = cap_rec, win_rec, beta_rec
        result.u_desired, result.u_applied, result.overridden = ud_rec, ua_rec, ov_rec
        result.disturbance = d_rec
    return result
