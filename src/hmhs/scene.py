"""The scene: one model object for one controlled vehicle and N >= 1 hidden-mode agents.

A :class:`Scene` holds every number of the model once (one ``dt``, one detection window) and
derives everything else from it, once, lazily (cached on the frozen instance): per-agent hidden
mode systems and estimators (validated against Def. 10), acceleration bounds of ``Reach(q̂)``
(Lemma 1), the supervisor (:class:`hmhs.supervisor.plans.PlanSupervisor`), capture sets per
joint estimate, an online controller for external simulators and the closed loop for
:func:`hmhs.simulate.simulate_scene`. Construction only validates (cheap: integrations rebuild
scenes as vehicles come and go); ``dataclasses.replace(scene, dt=0.5)`` builds a new, validated
scene whose detection rules, supervisor and capture sets all use the new ``dt``.

State vector ``x = (p0, v0, p1, v1, ..., pN, vN)``: the controlled vehicle first, then the agents in
order. Joint estimate: a tuple of per-agent frozensets of mode names (the product estimator,
docs/scene.md: it satisfies Def. 10 when each factor does).

Examples
--------
>>> from hmhs.kinematics import LongitudinalDynamics
>>> from hmhs.scene import Agent, ConflictZone, Mode, Scene
>>> car = LongitudinalDynamics(vmin=2.0, vmax=30.0)
>>> human = Agent("west", car, modes=(Mode("go", 0.5), Mode("stop", -0.5)), d_bar=0.3,
...               zones=(ConflictZone(ego=(100.0, 110.0), agent=(50.0, 60.0)),))
>>> scene = Scene(ego=car, u_bounds=(-1.0, 1.0), agents=(human,), dt=0.1)
>>> [sorted(q) for q in scene.initial_estimate]     # sorted: a frozenset's repr order varies
[['go', 'stop']]
>>> bool(scene.capture_set(scene.initial_estimate).contains([0.0, 10.0, 0.0, 10.0]))
False
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hmhs import tolerances
from hmhs.capture import describe_estimate as _fmt
from hmhs.errors import EstimatorError, ModelError, StateError, field_error
from hmhs.kinematics import LongitudinalDynamics, check_finite, check_interval

if TYPE_CHECKING:
    from hmhs.estimator import DetectionRule, Estimator
    from hmhs.model import HiddenModeSystem
    from hmhs.supervisor.plans import PlanCaptureSet, PlanSupervisor

__all__ = [
    "Agent",
    "ConflictZone",
    "ControllerStep",
    "EstimatorSpec",
    "Mode",
    "MovingAverageDetection",
    "Scene",
    "SceneController",
    "SceneLoop",
]

JointEstimate = tuple[frozenset[str], ...]


@dataclass(frozen=True)
class Mode:
    """A hidden driving mode: its nominal acceleration ``β`` (the agent's input is ``β + d``)."""

    name: str
    beta: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise field_error(ModelError, "name", "must be a non-empty string", self.name)
        object.__setattr__(self, "beta", check_finite(ModelError, f"{self.name}.beta", self.beta))


@dataclass(frozen=True)
class ConflictZone:
    """A conflict zone ``Z0 × Z``: ``ego = (lo, hi)`` on the controlled vehicle's path and
    ``agent = (lo, hi)`` on the agent's path (metres, closed intervals, ``lo < hi``)."""

    ego: tuple[float, float]
    agent: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "ego", check_interval(ModelError, "ego", self.ego))
        object.__setattr__(self, "agent", check_interval(ModelError, "agent", self.agent))


@dataclass(frozen=True)
class EstimatorSpec:
    """The discrete part of an agent's estimator (Def. 10), built by the scene.

    Parameters
    ----------
    modes : sequence of sets of mode names
        Estimator modes ``Q̂`` (the first is the initial estimate unless ``initial`` is given).
    events : sequence of str
        Estimator events ``Y`` without ε.
    transitions : mapping (estimate, event) -> estimate
        ``R̂``; unlisted pairs keep the estimate.
    initial : set of mode names, optional
    names : sequence of str, optional
        Display names of the estimator modes (default ``{a,b}`` style, sorted).
    """

    modes: tuple[frozenset[str], ...]
    events: tuple[str, ...]
    transitions: tuple[tuple[frozenset[str], str, frozenset[str]], ...]
    initial: frozenset[str] | None = None
    names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        modes = tuple(frozenset(m) for m in self.modes)
        object.__setattr__(self, "modes", modes)
        object.__setattr__(self, "events", tuple(self.events))
        trans = self.transitions
        if isinstance(trans, Mapping):
            trans = tuple((frozenset(k[0]), k[1], frozenset(v)) for k, v in trans.items())
        else:
            trans = tuple((frozenset(a), e, frozenset(b)) for a, e, b in trans)
        object.__setattr__(self, "transitions", trans)
        if self.initial is not None:
            object.__setattr__(self, "initial", frozenset(self.initial))
        if self.names is not None:
            names = tuple(self.names)
            if len(names) != len(modes):
                raise field_error(EstimatorError, "names", f"must hold {len(modes)} names", names)
            object.__setattr__(self, "names", names)


@dataclass(frozen=True)
class MovingAverageDetection:
    """Moving-average threshold events (Sec. VIII, generalised) for one agent.

    At each sample the scene's rule computes ``β̂ = (v(t) − v(t − T)) / T`` with the scene's
    ``window`` ``T`` and ``dt`` and emits, among the events with ``β̂ < θ_y − g``, the one with
    the lowest threshold (:class:`hmhs.detection.MovingAverageThresholdRule`). The step and the
    window are the scene's (never stored here), so the rule cannot be sampled at another step
    than the supervisor.

    Def. 10 (i) is checked when the scene is built: an event ``y`` fired at ``q̂`` rules out the
    modes ``q ∈ q̂ \\ R̂(q̂, y)``; while the agent is in ``q`` its past modes in the window can
    only be modes that reach ``q`` (``Pred*(q)``), each with acceleration at least
    ``min(0, k1 (β − d̄) − k2 vmax² − k3)`` (0 when saturated), so ``β̂`` is at least the
    minimum ``L_q`` of these; the scene requires ``θ_y <= L_q``.

    Parameters
    ----------
    thresholds : mapping event name -> θ, or sequence of (event name, θ)
    """

    thresholds: tuple[tuple[str, float], ...]

    def __post_init__(self) -> None:
        th = self.thresholds
        items = th.items() if isinstance(th, Mapping) else th
        clean = []
        for name, theta in items:
            if not isinstance(name, str):
                raise field_error(ModelError, "thresholds", "event names must be strings", name)
            clean.append((name, check_finite(ModelError, f"thresholds[{name!r}]", theta)))
        object.__setattr__(self, "thresholds", tuple(clean))


class DetectionSpec(Protocol):
    """What :attr:`Agent.detection` may hold: builds a rule from the scene (its ``dt``)."""

    def build(self, scene: Scene, agent: int) -> DetectionRule: ...  # pragma: no cover


@dataclass(frozen=True)
class Agent:
    """One human-driven (uncontrolled) vehicle with hidden modes.

    Parameters
    ----------
    name : str
    dynamics : LongitudinalDynamics
        Its longitudinal model; its input is its acceleration ``β_q + d`` (``k1 = 1, k2 = k3 = 0``
        for a pure acceleration).
    modes : sequence of Mode
        Hidden modes (name, β).
    d_bar : float
        Disturbance bound, ``|d| <= d̄``, ``d̄ >= 0``.
    zones : sequence of ConflictZone
        Its conflict zone(s) with the controlled vehicle (at least one).
    transitions : mapping (mode, event) -> mode, optional
        Mode transitions ``R`` (uncontrolled events); none by default.
    initial_modes : set of mode names, optional
        ``q̄o`` (default: every mode).
    estimator : EstimatorSpec, optional
        Default: the trivial estimator (one estimate ``Reach(q̄o)``).
    detection : MovingAverageDetection or DetectionSpec, optional
        Default: none (the estimate never moves).
    envelope : (low, high), optional
        Physical acceleration envelope (m/s², e.g. emergency braking and full acceleration) for
        when the driver leaves the model: it must contain every mode band. With it, a model
        monitor that flags the agent (:mod:`hmhs.monitor`) makes the supervisor bound the agent
        by the envelope from then on; without it a flag is only recorded.
    """

    name: str
    dynamics: LongitudinalDynamics
    modes: tuple[Mode, ...]
    d_bar: float
    zones: tuple[ConflictZone, ...]
    transitions: tuple[tuple[str, str, str], ...] = ()
    initial_modes: frozenset[str] | None = None
    estimator: EstimatorSpec | None = None
    detection: Any = None
    envelope: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        n = self.name if isinstance(self.name, str) and self.name else None
        if n is None:
            raise field_error(ModelError, "name", "must be a non-empty string", self.name)
        if not isinstance(self.dynamics, LongitudinalDynamics):
            raise field_error(ModelError, f"{n}.dynamics", "must be a LongitudinalDynamics",
                              type(self.dynamics).__name__)
        modes = tuple(self.modes)
        if not modes or not all(isinstance(m, Mode) for m in modes):
            raise field_error(ModelError, f"{n}.modes", "must be a non-empty sequence of Mode",
                              modes)
        names = [m.name for m in modes]
        if len(set(names)) != len(names):
            raise field_error(ModelError, f"{n}.modes", "mode names must be unique", names)
        object.__setattr__(self, "modes", modes)
        d_bar = check_finite(ModelError, f"{n}.d_bar", self.d_bar)
        if d_bar < 0:
            raise field_error(ModelError, f"{n}.d_bar", "must be >= 0", d_bar)
        object.__setattr__(self, "d_bar", d_bar)
        zones = tuple(self.zones) if not isinstance(self.zones, ConflictZone) else (self.zones,)
        if not zones or not all(isinstance(z, ConflictZone) for z in zones):
            raise field_error(ModelError, f"{n}.zones",
                              "must be a non-empty sequence of ConflictZone", self.zones)
        object.__setattr__(self, "zones", zones)
        trans = self.transitions
        items = (((k[0], k[1]), v) for k, v in trans.items()) if isinstance(trans, Mapping) else (
            ((a, e), b) for a, e, b in trans)
        clean = []
        for (a, e), b in items:
            for m in (a, b):
                if m not in names:
                    raise field_error(ModelError, f"{n}.transitions[{a!r}, {e!r}]",
                                      f"unknown mode; modes are {names}", m)
            clean.append((a, e, b))
        object.__setattr__(self, "transitions", tuple(clean))
        if self.initial_modes is not None:
            init = frozenset(self.initial_modes)
            if not init or not init <= set(names):
                raise field_error(ModelError, f"{n}.initial_modes",
                                  f"must be a non-empty subset of {names}", sorted(init))
            object.__setattr__(self, "initial_modes", init)
        if self.estimator is not None and not isinstance(self.estimator, EstimatorSpec):
            raise field_error(ModelError, f"{n}.estimator", "must be an EstimatorSpec",
                              type(self.estimator).__name__)
        if self.envelope is not None:
            from hmhs.monitor import Envelope

            try:
                env = Envelope(*self.envelope)
            except ModelError as exc:
                raise ModelError(f"{n}.{exc}") from None
            except (TypeError, ValueError):
                raise field_error(ModelError, f"{n}.envelope", "must be (low, high) in m/s^2",
                                  self.envelope) from None
            lo, hi = self.accel_bounds(names)
            if not env.covers(lo, hi):
                raise field_error(ModelError, f"{n}.envelope",
                                  f"must contain every mode band [{lo!r}, {hi!r}]",
                                  (env.low, env.high))
            object.__setattr__(self, "envelope", (env.low, env.high))

    @property
    def mode_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modes)

    @property
    def beta(self) -> dict[str, float]:
        return {m.name: m.beta for m in self.modes}

    @property
    def bands(self) -> tuple[tuple[float, float], ...]:
        """Every mode's acceleration band ``[β − d̄, β + d̄]`` (what :mod:`hmhs.monitor` checks)."""
        return tuple((m.beta - self.d_bar, m.beta + self.d_bar) for m in self.modes)

    def accel_bounds(self, modes: Iterable[str]) -> tuple[float, float]:
        """``(min β − d̄, max β + d̄)`` over ``modes``: the input band (Def. 10 (iii), Prop. 15)."""
        b = [self.beta[q] for q in modes]
        return (min(b) - self.d_bar, max(b) + self.d_bar)


@dataclass(frozen=True)
class ControllerStep:
    """One step of :class:`SceneController`.

    Attributes
    ----------
    u : float
        Input to apply for the next ``dt``.
    overridden : bool
        The desired input was refused.
    estimate : tuple of frozenset
        The joint estimate after this observation.
    in_capture : bool
        The measured state is in the capture set of that estimate.
    margin : float
        Seconds of slack of the best known plan after applying ``u`` (``inf``: no conflict left;
        negative: none feasible).
    """

    u: float
    overridden: bool
    estimate: JointEstimate
    in_capture: bool
    margin: float


@dataclass(frozen=True)
class Scene:
    """One controlled vehicle and N >= 1 hidden-mode agents (module docstring).

    Parameters
    ----------
    ego : LongitudinalDynamics
        The controlled vehicle.
    u_bounds : (float, float)
        Its input range ``[u_L, u_H]``.
    agents : sequence of Agent
        N >= 1 agents with distinct names.
    dt : float
        Sampling period of the supervisor, estimators and closed loop (s), ``> 0``.
    window : float
        Detection window ``T`` (s) of the moving-average rules, a positive multiple of ``dt``
        (used only by agents with a detection rule).
    family : {"constant", "switch-once"}, optional
        Plan family of the supervisor (default: ``"constant"`` for one zone, which is Prop. 15,
        ``"switch-once"`` otherwise; see :mod:`hmhs.supervisor.plans`).
    horizon : float
        Switch horizon (s) of the ``"switch-once"`` family.
    name : str
    measurement : hmhs.measurement.MeasurementModel, optional
        Bounds of the reading errors of every vehicle (the controlled one first; one number or
        ``N + 1``) and the measurement and actuation delays (multiples of ``dt``). With it the
        detection thresholds allow for each agent's speed error (docs/noise.md), and the closed
        loop and :meth:`controller` decide for every state consistent with the readings
        (:class:`hmhs.supervisor.robust.SceneMeasuredController`). None: exact, undelayed
        measurements (the same as a zero model, which gives identical results).
    """

    ego: LongitudinalDynamics
    u_bounds: tuple[float, float]
    agents: tuple[Agent, ...]
    dt: float
    window: float = 1.0
    family: str | None = None
    horizon: float = 60.0
    name: str = "scene"
    measurement: Any = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.ego, LongitudinalDynamics):
            raise field_error(ModelError, "ego", "must be a LongitudinalDynamics",
                              type(self.ego).__name__)
        object.__setattr__(self, "u_bounds", check_interval(ModelError, "u_bounds", self.u_bounds))
        agents = (self.agents,) if isinstance(self.agents, Agent) else tuple(self.agents)
        if not agents:
            raise field_error(ModelError, "agents", "must hold at least one agent")
        for i, a in enumerate(agents):
            if not isinstance(a, Agent):
                raise field_error(ModelError, f"agents[{i}]", "must be an Agent", type(a).__name__)
        names = [a.name for a in agents]
        if len(set(names)) != len(names):
            raise field_error(ModelError, "agents", "names must be unique", names)
        object.__setattr__(self, "agents", agents)
        dt = check_finite(ModelError, "dt", self.dt)
        if dt <= 0:
            raise field_error(ModelError, "dt", "must be > 0", dt)
        object.__setattr__(self, "dt", dt)
        window = check_finite(ModelError, "window", self.window)
        object.__setattr__(self, "window", window)
        if any(a.detection is not None for a in agents) and tolerances.steps_of(window, dt) is None:
            raise field_error(ModelError, "window", f"must be a positive multiple of dt = {dt!r} "
                              "(the detection rules sample at the supervisor's step, Def. 10)",
                              window)
        from hmhs.supervisor.plans import FAMILIES

        if self.measurement is not None:
            from hmhs.measurement import MeasurementModel

            if not isinstance(self.measurement, MeasurementModel):
                raise field_error(ModelError, "measurement", "must be a MeasurementModel",
                                  type(self.measurement).__name__)
            try:
                self.measurement.errors(len(agents) + 1)
                self.measurement.delay_steps(dt)
            except ModelError as exc:
                raise ModelError(f"measurement.{exc}") from None
        if self.family is not None and self.family not in FAMILIES:
            raise field_error(ModelError, "family", f"must be one of {list(FAMILIES)}", self.family)
        hz = check_finite(ModelError, "horizon", self.horizon)
        if hz < 0:
            raise field_error(ModelError, "horizon", "must be >= 0", hz)
        object.__setattr__(self, "horizon", hz)
        for a in agents:
            det = a.detection
            if det is None:
                continue
            if isinstance(det, MovingAverageDetection):
                events = set(a.estimator.events) if a.estimator is not None else set()
                for ev, _ in det.thresholds:
                    if ev not in events:
                        raise field_error(ModelError, f"{a.name}.detection.thresholds[{ev!r}]",
                                          f"is not an event of the agent's estimator "
                                          f"{sorted(events)}")
            elif not callable(getattr(det, "build", None)):
                raise field_error(ModelError, f"{a.name}.detection",
                                  "must be a MovingAverageDetection or have build(scene, agent)",
                                  type(det).__name__)

    # --- structure -----------------------------------------------------------------------

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def state_dim(self) -> int:
        """``2 N + 2``."""
        return 2 * len(self.agents) + 2

    @property
    def state_names(self) -> tuple[str, ...]:
        out = ["p0", "v0"]
        for i in range(1, len(self.agents) + 1):
            out += [f"p{i}", f"v{i}"]
        return tuple(out)

    @property
    def zones(self) -> tuple[tuple[int, ConflictZone], ...]:
        """Every conflict zone with the index of its agent, in agent order."""
        return tuple((i, z) for i, a in enumerate(self.agents) for z in a.zones)

    @property
    def plan_family(self) -> str:
        """The supervisor's plan family (``family`` or its default)."""
        if self.family is not None:
            return self.family
        return "constant" if len(self.zones) == 1 else "switch-once"

    def _cached(self, key: str, make: Callable[[], Any]) -> Any:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    # --- per-agent model and estimators (Def. 1-5, Def. 10) --------------------------------

    @property
    def systems(self) -> tuple[HiddenModeSystem, ...]:
        """Per-agent hidden mode systems ``H_i`` on ``(p_i, v_i)`` (Def. 1-4)."""
        return tuple(_agent_parts(a)[0] for a in self.agents)

    @property
    def estimators(self) -> tuple[Estimator, ...]:
        """Per-agent estimators, validated against Def. 10 on :attr:`systems` (and the
        detection thresholds against Def. 10 (i), :class:`MovingAverageDetection`)."""
        return tuple(_agent_parts(a)[1] for a in self.agents)

    @property
    def initial_estimate(self) -> JointEstimate:
        return tuple(e.initial for e in self.estimators)

    @property
    def estimate_names(self) -> tuple[tuple[str, ...], ...]:
        """Per agent, display names of its estimator modes (estimator order)."""
        out = []
        for a, est in zip(self.agents, self.estimators, strict=True):
            if a.estimator is not None and a.estimator.names is not None:
                out.append(a.estimator.names)
            else:
                out.append(tuple(_fmt(q) for q in est.modes))
        return tuple(out)

    @property
    def accel_bounds(self) -> tuple[dict[frozenset[str], tuple[float, float]], ...]:
        """Per agent, ``q̂ -> (a_low, a_high)`` of ``Reach(q̂)`` (Lemma 1), estimator order."""
        return tuple(dict(_agent_parts(a)[2]) for a in self.agents)

    @property
    def speed_errors(self) -> np.ndarray:
        """``ē_v`` per vehicle, ``(N + 1,)`` (ego first; zeros without a measurement model)."""
        if self.measurement is None:
            return np.zeros(len(self.agents) + 1)
        return self.measurement.errors(len(self.agents) + 1)[1]

    @property
    def measured(self) -> bool:
        """Whether the closed loop senses through the measurement filter (a measurement model or
        an envelope is configured)."""
        return self.measurement is not None or any(a.envelope is not None for a in self.agents)

    def detection_rule(self, agent: int) -> DetectionRule:
        """A fresh detection rule for agent ``agent`` sampled at this scene's ``dt``; its
        thresholds allow for the agent's speed error bound (:attr:`speed_errors`): moving
        average lowered by ``2 ē_v / T`` (docs/noise.md)."""
        from hmhs.detection import MovingAverageThresholdRule, SilentRule

        a = self.agents[agent]
        est = self.estimators[agent]
        det = a.detection
        if det is None:
            return SilentRule()
        if isinstance(det, MovingAverageDetection):
            return MovingAverageThresholdRule(
                self.window, self.dt, [(est.event_index(ev), th) for ev, th in det.thresholds],
                a.dynamics.vmax, speed_error=float(self.speed_errors[agent + 1]),
            )
        rule = det.build(self, agent)
        # a rule that samples at another step than the supervisor breaks Def. 10 (issue 9)
        steps = getattr(rule, "window_steps", None)
        window = getattr(rule, "window", None)
        if steps is not None and window is not None and tolerances.steps_of(
            float(window), self.dt
        ) != int(steps):
            raise field_error(ModelError, f"{a.name}.detection",
                              f"built a rule sampled at another step than dt = {self.dt!r}",
                              (window, steps))
        rule_dt = getattr(rule, "dt", None)
        if rule_dt is not None and abs(float(rule_dt) - self.dt) > tolerances.guard(self.dt):
            raise field_error(ModelError, f"{a.name}.detection",
                              f"built a rule with dt != scene dt = {self.dt!r}", rule_dt)
        return rule

    # --- supervisor, capture sets -----------------------------------------------------------

    def supervisor(self) -> PlanSupervisor:
        """The supervisor (cached): plan family :attr:`plan_family`, Lemma 1 bounds."""

        def make() -> PlanSupervisor:
            from hmhs.supervisor.plans import PlanSupervisor, Zone

            return PlanSupervisor(
                self.ego, self.u_bounds, [a.dynamics for a in self.agents],
                [Zone(i, z.ego, z.agent) for i, z in self.zones], self.accel_bounds, self.dt,
                family=self.plan_family, horizon=self.horizon,
            )

        return self._cached("supervisor", make)

    def capture_set(self, estimate: Sequence[Iterable[str]]) -> PlanCaptureSet:
        """Capture set of a joint estimate (``.contains(states (..., 2N+2))``)."""
        return self.supervisor().capture_set(estimate)

    def supervisor_ignoring(self, agents: Iterable[int]) -> PlanSupervisor:
        """A supervisor that ignores the zones of some agents (negative controls only)."""
        from hmhs.supervisor.plans import PlanSupervisor, Zone

        skip = set(agents)
        zones = [Zone(i, z.ego, z.agent) for i, z in self.zones if i not in skip]
        if not zones:
            raise field_error(ModelError, "agents", "would ignore every conflict zone", sorted(skip))
        return PlanSupervisor(
            self.ego, self.u_bounds, [a.dynamics for a in self.agents], zones, self.accel_bounds,
            self.dt, family=self.plan_family, horizon=self.horizon,
        )

    def closed_loop(
        self,
        *,
        supervised: bool = True,
        estimation: bool = True,
        observe: Callable[[int, np.ndarray], np.ndarray] | None = None,
        ignore_agents: Iterable[int] = (),
        errors: Any = None,
        wrap: Callable[[Any], Any] | None = None,
    ) -> SceneLoop:
        """The closed loop of :func:`hmhs.simulate.simulate_scene`.

        Parameters
        ----------
        supervised : bool
            Include the supervisor (False: the driver alone).
        estimation : bool
            Run the detection rules (False: every estimate stays at its initial value).
        observe : callable, optional
            ``observe(k, true_states (n, 2N+2)) -> measured states (n, 2N+2)``: what the
            estimators and the supervisor see at step ``k`` (default: the true state). Not
            together with a measurement model (that senses by itself).
        ignore_agents : iterable of int
            Agents whose zones the supervisor ignores (negative control).
        errors : hmhs.measurement.ErrorSetting, optional
            Simulated sensing: its model replaces :attr:`measurement`, its envelope (if any)
            becomes the envelope of every agent without one; its policy, seed and period make
            the error sequences, and ``robust=False`` is the negative control (supervisor and
            estimators treat the readings as the state).
        wrap : callable, optional
            ``wrap(decider) -> decider``: wraps the object that decides the input (campaigns
            measure each step through it); ``decider`` is None for an unsupervised loop.
        """
        import dataclasses

        scene = self
        policy, seed, period, robust = None, 0, None, True
        if errors is not None:
            from hmhs.measurement import ErrorSetting

            if not isinstance(errors, ErrorSetting):
                raise field_error(ModelError, "errors", "must be an ErrorSetting",
                                  type(errors).__name__)
            agents = self.agents
            if errors.envelope is not None:
                agents = tuple(a if a.envelope is not None else
                               dataclasses.replace(a, envelope=errors.envelope) for a in agents)
            scene = dataclasses.replace(self, measurement=errors.model, agents=agents)
            policy, seed, period, robust = errors.policy, errors.seed, errors.period, errors.robust
        if observe is not None and scene.measured and supervised:
            raise field_error(ModelError, "observe", "cannot be combined with a measurement model "
                              "(the loop senses through it)")
        ignore = tuple(sorted(set(ignore_agents)))
        return SceneLoop(scene, supervised=bool(supervised), estimation=bool(estimation),
                         observe=observe, ignore_agents=ignore, error_policy=policy,
                         error_seed=int(seed), error_period=period, robust=bool(robust), wrap=wrap)

    def controller(self) -> SceneController:
        """A fresh online controller for an external simulator (SUMO, Gymnasium)."""
        return SceneController(self)

    def check_state(self, x: Any, field_name: str = "state") -> np.ndarray:
        """Validate one state or a batch ``(..., 2N+2)``; returns a float array."""
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 0 or arr.shape[-1] != self.state_dim:
            raise field_error(StateError, field_name,
                              f"must have shape (..., {self.state_dim}) = {self.state_names}",
                              arr.shape)
        return arr


# --- helpers -----------------------------------------------------------------------------------


def _agent_parts(a: Agent) -> tuple[HiddenModeSystem, Estimator, tuple]:
    try:
        hash(a)
    except TypeError:  # a custom, unhashable detection spec: no caching
        return _agent_parts_uncached(a)
    return _agent_parts_cached(a)


def _agent_parts_uncached(a: Agent) -> tuple[HiddenModeSystem, Estimator, tuple]:
    """System, validated estimator and Lemma 1 bounds of one agent, cached by its (frozen,
    hashable) spec: integrations rebuild scenes as vehicles come and go, mostly with agents seen
    before."""
    sys_ = _agent_system(a)
    est = _agent_estimator(a, sys_)
    if isinstance(a.detection, MovingAverageDetection):
        _check_thresholds(a, sys_, est)
    bounds = tuple((q, a.accel_bounds(sys_.reach(q))) for q in est.modes)
    return sys_, est, bounds


_agent_parts_cached = lru_cache(maxsize=4096)(_agent_parts_uncached)


def _agent_system(a: Agent) -> HiddenModeSystem:
    from hmhs.model import HiddenModeSystem
    from hmhs.sets import Box

    dyn = a.dynamics
    events = sorted({e for _, e, _ in a.transitions})

    def field_of(beta: float) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        def f(x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=float)
            acc = dyn.rate(x[..., 1], beta + np.asarray(d, dtype=float)[..., 0])
            return np.stack(np.broadcast_arrays(x[..., 1], acc), axis=-1)

        return f

    lo = min(z.agent[0] for z in a.zones)
    hi = max(z.agent[1] for z in a.zones)
    return HiddenModeSystem(
        modes=a.mode_names,
        events=events,
        transitions={(s, e): t for s, e, t in a.transitions},
        dynamics={m.name: field_of(m.beta) for m in a.modes},
        state_dim=2,
        control_set=Box([0.0], [0.0]),
        disturbance_set=Box([-a.d_bar], [a.d_bar]),
        unsafe=Box([lo, -np.inf], [hi, np.inf]),
        initial_modes=a.initial_modes,
        state_names=(f"p_{a.name}", f"v_{a.name}"),
    )


def _agent_estimator(a: Agent, sys_: HiddenModeSystem) -> Estimator:
    from hmhs.estimator import Estimator, trivial_estimator

    spec = a.estimator
    try:
        if spec is None:
            return trivial_estimator(sys_)
        return Estimator(
            modes=list(spec.modes), events=spec.events,
            transitions={(s, e): t for s, e, t in spec.transitions},
            initial=spec.initial, system=sys_,
        )
    except EstimatorError as exc:
        raise EstimatorError(f"{a.name}.estimator: {exc}") from None


def _check_thresholds(a: Agent, sys_: HiddenModeSystem, est: Estimator) -> None:
    """Def. 10 (i) for moving-average thresholds (argument on MovingAverageDetection)."""
    dyn = a.dynamics
    det = a.detection
    assert isinstance(det, MovingAverageDetection)
    floor = {
        m.name: min(0.0, dyn.k1 * (m.beta - a.d_bar) - dyn.k2 * dyn.vmax**2 - dyn.k3)
        for m in a.modes
    }
    lower = {q: min(floor[p] for p in a.mode_names if q in sys_.reach({p}))
             for q in a.mode_names}
    theta = dict(det.thresholds)
    for (source, event), target in est.transitions.items():
        if event not in theta:
            continue
        for q in sorted(source - target):
            if theta[event] > lower[q]:
                raise field_error(
                    EstimatorError, f"{a.name}.detection.thresholds[{event!r}]",
                    f"rules out mode {q!r} of {_fmt(source)} but its average acceleration can be "
                    f"as low as {lower[q]!r} (Def. 10 (i) needs threshold <= that)",
                    theta[event],
                )


@dataclass(frozen=True)
class SceneLoop:
    """The closed loop of a :class:`hmhs.scene.Scene` (built by ``Scene.closed_loop``).

    Parameters
    ----------
    scene : Scene
    supervised : bool
        Include the supervisor.
    estimation : bool
        Run the agents' detection rules (False: the estimates stay at their initial values).
    observe : callable or None
        ``observe(k, true_states (n, 2N+2)) -> measured (n, 2N+2)``: what the estimators and the
        supervisor see at step ``k`` (default: the true states).
    ignore_agents : tuple of int
        Agents whose zones the supervisor ignores (negative controls).
    error_policy : str or None
        Simulated reading errors (``hmhs.measurement.ERROR_POLICIES``; None: exact readings,
        delays only). Used when the scene is :attr:`Scene.measured`.
    error_seed : int
        Seed of the error sequences.
    error_period : int or None
        Square-wave period (steps) of the adversarial errors (None: twice the detection window
        for moving-average rules, 2 for per-step rules).
    robust : bool
        False: the negative control (the errors are there, supervisor and estimators ignore them).
    wrap : callable or None
        ``wrap(decider) -> decider`` (``Scene.closed_loop``).
    """

    scene: Scene
    supervised: bool = True
    estimation: bool = True
    observe: Callable[[int, np.ndarray], np.ndarray] | None = None
    ignore_agents: tuple[int, ...] = ()
    error_policy: str | None = None
    error_seed: int = 0
    error_period: int | None = None
    robust: bool = True
    wrap: Callable[[Any], Any] | None = None

    @property
    def dt(self) -> float:
        return float(self.scene.dt)

    @property
    def measured(self) -> bool:
        """Decisions go through the measurement filter (supervised and the scene is measured)."""
        return self.supervised and self.scene.measured

    def supervisor(self) -> Any:
        """The supervisor of the loop (None when unsupervised)."""
        if not self.supervised:
            return None
        if self.ignore_agents:
            return self.scene.supervisor_ignoring(self.ignore_agents)
        return self.scene.supervisor()

    def rule_scene(self) -> Scene:
        """The scene the detection rules are built from: the negative control's rules ignore
        the speed errors (thresholds of the exact model)."""
        import dataclasses

        if self.measured and not self.robust and self.scene.measurement is not None:
            return dataclasses.replace(self.scene, measurement=None)
        return self.scene

    def measured_controller(self) -> Any:
        """A fresh :class:`hmhs.supervisor.robust.SceneMeasuredController` for this loop."""
        from hmhs.measurement import MeasurementModel
        from hmhs.supervisor.robust import SceneMeasuredController

        scene = self.scene
        model = scene.measurement if scene.measurement is not None else MeasurementModel()
        return SceneMeasuredController(
            self.supervisor(), model, [a.bands for a in scene.agents],
            [a.envelope for a in scene.agents], window_steps=_window_steps(scene),
            robust=self.robust)

    def sensor(self, batch: int) -> Any:
        """The simulated, noisy and delayed sensor of a batch (``hmhs.measurement.Sensor``); the
        adversarial period defaults to 2 steps when some agent has a per-step (not a moving
        average) rule."""
        from hmhs.measurement import MeasurementModel, Sensor, SensorErrors

        scene = self.scene
        per_step_rule = any(a.detection is not None
                            and not isinstance(a.detection, MovingAverageDetection)
                            for a in scene.agents)
        model = scene.measurement if scene.measurement is not None else MeasurementModel()
        errors = None
        if self.error_policy is not None:
            period = self.error_period or (2 if per_step_rule else max(2 * _window_steps(scene), 2))
            errors = SensorErrors(model, scene.n_agents + 1, int(batch), self.error_policy,
                                  np.random.default_rng(self.error_seed), period)
        return Sensor(model, scene.dt, errors)


def _window_steps(scene: Scene) -> int:
    return tolerances.steps_of(scene.window, scene.dt) or 1


# --- online controller ---------------------------------------------------------------------------


class SceneController:
    """Online supervisor for an external simulator: estimates + decisions, one step at a time.

    ``step(x_measured, u_desired)`` feeds the measured joint state to every agent's detection
    rule (the estimate update of Def. 10), then asks the supervisor for the input to hold for the
    next ``dt``. Call it once per ``scene.dt`` of simulated time, starting after :meth:`reset`.

    With a measurement model or an envelope (:attr:`Scene.measured`), ``x_measured`` is a reading
    within the model's error bounds of the state ``m`` steps ago (``m`` the measurement delay in
    steps); the controller keeps the box of consistent states, runs one model monitor per agent,
    decides for the whole box propagated over the actuation delay, and returns the input to apply
    now (the one decided ``a`` steps ago; the desired input of the first step while the queue
    fills): :class:`hmhs.supervisor.robust.SceneMeasuredController` with one run. Without them
    the decisions are exactly those of the plain supervisor.
    """

    def __init__(self, scene: Scene) -> None:
        from hmhs.estimator import OnlineEstimate

        self.scene = scene
        self._sup = scene.supervisor()
        self._online = [
            OnlineEstimate(est, scene.detection_rule(i), batch=1)
            for i, est in enumerate(scene.estimators)
        ]
        self._measured = scene.closed_loop().measured_controller() if scene.measured else None
        if self._measured is not None:
            self._measured.margins = True  # ControllerStep.margin of every step
        self.reset()

    def reset(self) -> None:
        """Forget the history: estimates back to their initial values."""
        for o in self._online:
            o.reset()
        if self._measured is not None:
            self._measured.reset(1)
        self.steps = 0

    @property
    def estimate(self) -> JointEstimate:
        return tuple(o.estimates[0] for o in self._online)

    @property
    def model_violations(self) -> tuple[bool, ...]:
        """Per agent: flagged as outside its modes so far (always False without a model)."""
        if self._measured is None:
            return (False,) * self.scene.n_agents
        return tuple(bool(f) for f in self._measured.flagged()[0])

    def violations(self) -> list[dict[str, Any]]:
        """Every failed monitor test so far: ``{"agent", "episode", "time", "test"}``."""
        return [] if self._measured is None else self._measured.violations()

    def step(self, x_measured: Any, u_desired: float) -> ControllerStep:
        """Observe ``x_measured`` (``2N+2`` numbers), return the input to apply and diagnostics."""
        x = self.scene.check_state(x_measured, "x_measured").reshape(-1)
        if x.shape != (self.scene.state_dim,):
            raise field_error(StateError, "x_measured", f"must have {self.scene.state_dim} entries",
                              x.shape)
        ctl = self._measured
        if ctl is None:
            for i, o in enumerate(self._online):
                o.update(np.array([x[3 + 2 * i]]))
            est = self.estimate
            d = self._sup.decide_full(est, x, u_desired)
            inside = bool(self._sup.capture_set(est).contains(x))
            self.steps += 1
            return ControllerStep(d.u, d.overridden, est, inside, d.margin)
        ud = float(u_desired)
        ul, uh = self.scene.u_bounds
        if not (math.isfinite(ud) and ul <= ud <= uh):
            raise field_error(StateError, "u_desired", f"must be finite and in [{ul}, {uh}]", ud)
        y = x[None, :]
        if not np.isfinite(y).all():  # before the monitors see it
            raise field_error(StateError, "x_measured", "must be finite")
        ctl.observe(y, field="x_measured")  # range-checks the speeds
        if ctl.fresh:
            for i, o in enumerate(self._online):
                o.update(ctl.rule_input(i))
        est = self.estimate
        idx = self._sup.estimate_index(est)[None, :]
        u, ov = ctl.decide_batch(idx, y, np.array([ud]))
        inside = bool(self._sup.capture_set(est).contains(ctl.clipped(y))[0])
        self.steps += 1
        return ControllerStep(float(u[0]), bool(ov[0]), est, inside, float(ctl.last_margin[0]))
