"""The closed loop of a scene (:class:`SceneLoop`, run by ``hmhs.simulate.simulate_scene``) and its
online controller for external simulators (:class:`SceneController`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hmhs import tolerances
from hmhs.errors import StateError, field_error

if TYPE_CHECKING:
    pass
from hmhs.scene.parts import JointEstimate, MovingAverageDetection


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

    scene: Any  # hmhs.scene.Scene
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

    def rule_scene(self) -> Any:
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
            [a.envelope for a in scene.agents], window_steps=window_steps_of(scene),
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
            period = self.error_period or (2 if per_step_rule else max(2 * window_steps_of(scene), 2))
            errors = SensorErrors(model, scene.n_agents + 1, int(batch), self.error_policy,
                                  np.random.default_rng(self.error_seed), period)
        return Sensor(model, scene.dt, errors)


def window_steps_of(scene: Any) -> int:
    """Steps of the scene's detection window (at least 1)."""
    return tolerances.steps_of(scene.window, scene.dt) or 1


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

    def __init__(self, scene: Any) -> None:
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
