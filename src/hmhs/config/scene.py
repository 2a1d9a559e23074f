"""Scene files (``[[agents]]``): the cross-field checks and the :class:`hmhs.scene.Scene`
(stage 2; the schema is ``hmhs.config.schema.SceneFile``), and :class:`SceneModel`, the model
``hmhs.config.load`` returns for every file."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from hmhs.config.fields import (
    MAX_STEPS,
    as_tuples,
    check_interval,
    error_setting,
    from_validation,
    invalid,
    run_overrides,
)
from hmhs.config.schema import SceneFile
from hmhs.errors import ConfigError, HmhsError


def parse_scene(data: Mapping[str, Any]) -> SceneFile:
    """Stage 1 for scene files: types and shapes (one-line ``ConfigError`` with the path)."""
    try:
        return SceneFile.model_validate(dict(data))
    except ValidationError as exc:
        raise from_validation(exc, SceneFile) from None


def _suffix_event(modes: Sequence[str]) -> str:
    return "y_" + "".join(modes)


@dataclass(frozen=True)
class SceneModel:
    """A validated scenario file and its :class:`hmhs.scene.Scene`: what :func:`hmhs.config.load`
    returns for every file.

    A scene file (``[[agents]]``) is a scene of N agents; a two-agent file
    (``[agents.controlled]`` / ``[agents.uncontrolled]``) is a scene of one agent, loaded as the
    subclass :class:`hmhs.config.ScenarioModel`, which adds the paper's objects of that file
    (the game of Def. 22, the hidden mode system, the estimator, its supervisor and capture sets).

    Parameters
    ----------
    spec : SceneFile or ScenarioFile
        The validated file.
    source : str or None
        Where it was read from (a file path).

    Attributes
    ----------
    scene : hmhs.scene.Scene
        The model every command, campaign and falsifier consumes (built on first use).
    name : str
        The file's ``name``.
    dt : float
        The sampling step of the supervisor and the estimators.
    measurement : hmhs.measurement.ErrorSetting or None
        The ``[measurement]`` table.

    Examples
    --------
    >>> from hmhs import config
    >>> models = [config.load(config.example_path(n)) for n in ("crossing", "four-way")]
    >>> [isinstance(m, config.SceneModel) for m in models], [m.scene.n_agents for m in models]
    ([True, True], [1, 3])
    >>> [type(m).__name__ for m in models]
    ['ScenarioModel', 'SceneModel']
    """

    spec: Any
    source: str | None

    @functools.cached_property
    def scene(self) -> Any:
        """The file's ``hmhs.scene.Scene`` (a scene file: its ego and ``[[agents]]``)."""
        return _scene_of(self.spec)

    @property
    def name(self) -> str:
        """The file's ``name``."""
        return self.spec.name

    @property
    def dt(self) -> float:
        """The sampling step of the supervisor and the estimators (s)."""
        return float(self.scene.dt)

    @property
    def measurement(self) -> Any:
        """The ``[measurement]`` table as an ``hmhs.measurement.ErrorSetting`` (None if absent);
        its bounds are per vehicle (the controlled one first, or one number for all) and already
        in :attr:`scene`."""
        return error_setting(self.spec.measurement, self.spec.run.seed, self.dt)

    def closed_loop(self, **kwargs: Any) -> Any:
        """``scene.closed_loop(...)`` sensing through ``[measurement]`` when the file has one."""
        return self.scene.closed_loop(errors=self.measurement, **kwargs)

    def scenario(self, *, duration: float | None = None, seed: int | None = None) -> Any:
        """The ``hmhs.simulate.SceneScenario`` of ``[run]`` (overrides optional, validated).

        Examples
        --------
        >>> from hmhs import config
        >>> sc = config.load(config.example_path("four-way")).scenario(duration=5.0, seed=1)
        >>> sc.duration, sc.seed
        (5.0, 1)
        """
        from hmhs.simulate import SceneScenario

        run_overrides(duration, seed, self.dt, "scene.dt")
        run = self.spec.run
        return SceneScenario(
            run.initial_state, switch_times=[tuple(t) for t in run.switch_times] or None,
            duration=float(run.duration if duration is None else duration),
            desired_input=run.desired_input, disturbance=run.disturbance,
            seed=int(run.seed if seed is None else seed),
        )

    def campaign_model(self) -> Any:
        """``hmhs.campaign.core.CampaignScene`` of the scene and ``[campaign]``'s boxes.

        Examples
        --------
        >>> from hmhs import config
        >>> cs = config.load(config.example_path("four-way")).campaign_model()
        >>> cs.scene.n_agents, len(cs.positions), len(cs.speeds)
        (3, 4, 4)
        """
        from hmhs.campaign.core import CampaignScene

        c = self.spec.campaign
        return CampaignScene(self.scene, c.positions, c.speeds)

    def campaign_spec(self, params: Any = None, **overrides: Any) -> Any:
        """``hmhs.campaign.CampaignSpec`` of ``[campaign]``.

        Parameters
        ----------
        params : optional
            The campaign's model; default :meth:`campaign_model`. A two-agent file of the paper's
            intersection structure may give ``hmhs.examples.intersection.params_from_file(model)``
            instead (what ``hmhs evaluate --config`` runs there: the same metrics per supervisor,
            and the parameter record of that model).
        **overrides
            ``episodes``, ``seed``, ``chunk_size``, ``duration``, ``supervisors``,
            ``disturbance_scale``, ``measurement`` (None: the file's setting).

        Raises
        ------
        ConfigError
            An unknown setting, or a supervisor the scene does not have.

        Examples
        --------
        >>> from hmhs import config
        >>> spec = config.load(config.example_path("four-way")).campaign_spec(episodes=10)
        >>> spec.episodes, spec.params.scene.n_agents
        (10, 3)
        """
        from hmhs.campaign.core import CampaignScene, check_scene_supervisors
        from hmhs.campaign.episodes import EpisodeDistribution
        from hmhs.campaign.runner import CampaignSpec

        if params is None:
            params = self.campaign_model()
        c = self.spec.campaign
        settings = {"episodes": c.episodes, "seed": c.seed, "chunk_size": c.chunk_size,
                    # unset: CampaignSpec's own default, not the single run's duration
                    "duration": c.duration, "supervisors": c.supervisors,
                    "disturbance_scale": c.disturbance_scale, "measurement": self.measurement}
        unknown = sorted(set(overrides) - set(settings))
        if unknown:
            raise invalid(unknown[0], f"is not a campaign setting; settings are {sorted(settings)}")
        settings.update({k: v for k, v in overrides.items() if v is not None})
        settings = {k: v for k, v in settings.items() if v is not None}
        spec = CampaignSpec(distribution=EpisodeDistribution(**as_tuples(c.distribution)), params=params,
                            **settings)
        if isinstance(params, CampaignScene):  # a scene: its own supervisor names
            check_scene_supervisors(spec.supervisors, params.scene)
        return spec


def _check_scene_sizes(spec: SceneFile) -> None:
    """Seeds, switch times and sizes of a scene file, as for two-agent files, before the scene is
    built: a run, a campaign episode and the estimator window span at most MAX_STEPS steps."""
    dt = spec.scene.dt
    run, camp = spec.run, spec.campaign
    for path, seed in (("run.seed", run.seed), ("campaign.seed", camp.seed)):
        if seed < 0:
            raise invalid(path, "must be >= 0", seed)
    for name in ("episodes", "chunk_size"):
        if getattr(camp, name) < 1:
            raise invalid(f"campaign.{name}", "must be >= 1", getattr(camp, name))
    for i, times in enumerate(run.switch_times):
        for j, t in enumerate(times):
            if t < 0 or (j and t < times[j - 1]):
                raise invalid(f"run.switch_times[{i}][{j}]", "must be >= 0 and nondecreasing", t)
    if not (math.isfinite(dt) and dt > 0):
        return  # the Scene names it
    for path, value in (("run.duration", run.duration), ("campaign.duration", camp.duration),
                        ("scene.window", spec.scene.window)):
        if value / dt > MAX_STEPS:
            raise invalid(path, f"must span at most {MAX_STEPS} steps of scene.dt = {dt!r}", value)
    if camp.duration < dt:
        raise invalid("campaign.duration", f"must be >= scene.dt = {dt!r}", camp.duration)


def _scene_of(spec: SceneFile) -> Any:
    """Cross-field checks of a scene file, then its ``Scene`` (its own validation, Def. 10
    thresholds included, reported with the dotted path of the agent)."""
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

    _check_scene_sizes(spec)
    e = spec.ego
    if not e.vmin < e.vmax:
        raise invalid("ego.vmax", f"must be > vmin = {e.vmin!r}", e.vmax)
    if not e.u_low < e.u_high:
        raise invalid("ego.u_high", f"must be > u_low = {e.u_low!r}", e.u_high)
    if not spec.agents:
        raise invalid("agents", "must hold at least one agent")
    names = [a.name for a in spec.agents]
    if len(set(names)) != len(names):
        raise invalid("agents", "agent names must be unique", names)
    try:
        ego = LongitudinalDynamics(e.vmin, e.vmax, k1=e.k1, k2=e.k2, k3=e.k3)
    except HmhsError as exc:
        raise ConfigError(f"ego: {' '.join(str(exc).split())}") from None
    agents = []
    for i, a in enumerate(spec.agents):
        where = f"agents[{i}]"
        if not a.zones:
            raise invalid(f"{where}.zones", "must hold at least one zone")
        for j, z in enumerate(a.zones):
            check_interval(f"{where}.zones[{j}].ego", z.ego)
            check_interval(f"{where}.zones[{j}].agent", z.agent)
        chain = list(a.modes)
        if not chain:
            raise invalid(f"{where}.modes", "must define at least one mode")
        suffixes = [frozenset(chain[j:]) for j in range(len(chain))]
        events = [_suffix_event(chain[j:]) for j in range(1, len(chain))]
        for ev in a.thresholds:
            if ev not in events:
                raise invalid(f"{where}.thresholds.{ev}", f"unknown event; events are {events}")
        trans = {}
        for j in range(len(chain)):
            for k in range(j + 1, len(chain)):
                if _suffix_event(chain[k:]) in a.thresholds:
                    trans[(suffixes[j], _suffix_event(chain[k:]))] = suffixes[k]
        try:
            agents.append(Agent(
                a.name, LongitudinalDynamics(a.vmin, a.vmax), tuple(Mode(q, b) for q, b in a.modes.items()),
                a.d_bar, tuple(ConflictZone(ego=z.ego, agent=z.agent) for z in a.zones),
                transitions={(chain[j], "sigma"): chain[j + 1] for j in range(len(chain) - 1)},
                estimator=EstimatorSpec(tuple(suffixes), tuple(ev for ev in events if ev in a.thresholds),
                                        trans),
                detection=MovingAverageDetection(dict(a.thresholds)) if a.thresholds else None,
                envelope=a.envelope,
            ))
        except HmhsError as exc:
            raise ConfigError(f"{where}: {' '.join(str(exc).split())}") from None
    try:
        measurement = None
        if spec.measurement is not None:
            import dataclasses

            from hmhs.measurement import MeasurementModel

            m = spec.measurement
            try:
                measurement = MeasurementModel(m.position_error, m.speed_error, m.measurement_delay,
                                               m.actuation_delay)
            except HmhsError as exc:
                raise ConfigError(f"measurement.{' '.join(str(exc).split())}") from None
            if m.envelope is not None:  # one envelope for every agent without its own
                agents = [a if a.envelope is not None else dataclasses.replace(a, envelope=tuple(m.envelope))
                          for a in agents]
        scene = Scene(ego, (e.u_low, e.u_high), tuple(agents), dt=spec.scene.dt, window=spec.scene.window,
                      family=spec.scene.family, name=spec.name, measurement=measurement)
        scene.estimators  # noqa: B018 - builds and checks every estimator (Def. 10) now
        for i in range(len(agents)):
            scene.detection_rule(i)  # thresholds against Def. 10 (i)
    except HmhsError as exc:
        raise ConfigError(f"scene: {' '.join(str(exc).split())}") from None
    return scene


def build_scene(spec: SceneFile, source: str | None = None) -> SceneModel:
    """Stage 2 for scene files: cross-field checks, the ``Scene``, then ``[run]`` and
    ``[campaign]`` against it.

    Raises
    ------
    ConfigError
        The dotted field path and the violated constraint, one line.

    Examples
    --------
    >>> import tomllib
    >>> from hmhs import config
    >>> text = config.example_path("four-way").read_text(encoding="utf-8")
    >>> build_scene(config.parse_scene(tomllib.loads(text))).scene.n_agents
    3
    """
    model = SceneModel(spec, source)
    scene = model.scene
    agents = scene.agents
    dim = 2 * len(agents) + 2
    run = spec.run
    if len(run.initial_state) != dim:
        raise invalid("run.initial_state", f"must hold {dim} numbers (p, v of the ego, then of each agent)",
                   list(run.initial_state))
    if run.switch_times and len(run.switch_times) != len(agents):
        raise invalid("run.switch_times", f"must hold one list per agent ({len(agents)})",
                      len(run.switch_times))
    if run.duration < spec.scene.dt:
        raise invalid("run.duration", f"must be >= scene.dt = {spec.scene.dt!r}", run.duration)
    try:
        x0 = scene.check_state(np.array(run.initial_state), "run.initial_state")
    except HmhsError as exc:
        raise ConfigError(" ".join(str(exc).split())) from None
    del x0
    c = spec.campaign
    for name in ("positions", "speeds"):
        if len(getattr(c, name)) != len(agents) + 1:
            raise invalid(f"campaign.{name}", f"must hold {len(agents) + 1} ranges (ego first)",
                       len(getattr(c, name)))
    try:
        model.campaign_model()
        model.campaign_spec()
    except HmhsError as exc:
        raise ConfigError(f"campaign.{' '.join(str(exc).split())}") from None
    return model
