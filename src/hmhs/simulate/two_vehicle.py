"""The two-vehicle form of the closed loop (Sec. VIII, Fig. 3): :class:`TwoVehicleLoop` and
:class:`Scenario`, run by :func:`simulate` as a scene of one agent (:func:`two_vehicle_scene`) with
the scene loop (``hmhs.simulate.scene_loop``), the result repacked as a :class:`SimulationResult`.
A documented facade for the paper's names; the loop itself is written once."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, StateError, field_error
from hmhs.simulate.common import (
    DisturbancePolicy,
    InputPolicy,
    SwitchPolicy,
    as_batch,
    check_range,
    zone_hits,
)
from hmhs.simulate.results import SimulationResult
from hmhs.simulate.scene_loop import SceneScenario, simulate_scene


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
        check_range(
            x[:, col], float(agent.vmin), float(agent.vmax), f"initial_state[:, {col}] (speed)"
        )
    dist = scenario.disturbance
    if isinstance(dist, str) and dist not in ("uniform", "bang-bang"):
        raise field_error(
            ConfigError, "disturbance", "must be 'uniform', 'bang-bang', a number or a callable", dist
        )

    bound = float(loop.d_bar if scenario.disturbance_bound is None else scenario.disturbance_bound)

    def disturbance(t: float, xs: np.ndarray, mode: np.ndarray) -> np.ndarray:
        d = as_batch(dist(t, xs, mode[:, 0].copy()) if callable(dist) else dist, n, "disturbance")
        check_range(d, -bound, bound, "disturbance")
        return np.clip(d, -bound, bound)[:, None]

    def switches(t: float, xs: np.ndarray, mode: np.ndarray) -> np.ndarray:
        jumps = as_batch(switch_cb(t, xs, mode[:, 0].copy()), n, "switch_times(...)")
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
    return SimulationResult(
        r, loop.modes,
        {"conflict1": tuple(loop.conflict1), "conflict2": tuple(loop.conflict2),
         "u_bounds": tuple(loop.u_bounds), "estimate_sets": tuple(loop.estimator.modes)},
    )
