"""The :class:`Scene`: one controlled vehicle and N >= 1 hidden-mode agents (see ``hmhs.scene``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hmhs import tolerances
from hmhs.capture import describe_estimate as _fmt
from hmhs.errors import ModelError, StateError, field_error
from hmhs.kinematics import LongitudinalDynamics, check_finite, check_interval

if TYPE_CHECKING:
    from hmhs.estimator import DetectionRule, Estimator
    from hmhs.model import HiddenModeSystem
    from hmhs.supervisor.plans import PlanCaptureSet, PlanSupervisor
from hmhs.scene.loop import SceneController, SceneLoop
from hmhs.scene.parts import Agent, ConflictZone, JointEstimate, MovingAverageDetection, agent_parts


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
        return tuple(agent_parts(a)[0] for a in self.agents)

    @property
    def estimators(self) -> tuple[Estimator, ...]:
        """Per-agent estimators, validated against Def. 10 on :attr:`systems` (and the
        detection thresholds against Def. 10 (i), :class:`MovingAverageDetection`)."""
        return tuple(agent_parts(a)[1] for a in self.agents)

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
        return tuple(dict(agent_parts(a)[2]) for a in self.agents)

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
