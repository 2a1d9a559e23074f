"""The schemas of the two file formats (pydantic models; stage 1 of validation).

Two-agent scenario files (:class:`ScenarioFile`, Def. 22 / Sec. VIII) and scene files of N
agents (:class:`SceneFile`, ``[[agents]]``): types and shapes only; the cross-field checks
are in ``hmhs.config.scenario`` and ``hmhs.config.scene``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field

from hmhs.config.fields import (
    Disturbance,
    Int,
    Name,
    Pair,
    Real,
    State,
    StrictModel,
    Time,
    error_bounds,
    supervisor_names,
)

# --- the file's schema ------------------------------------------------------------------------


class _ControlledVehicle(StrictModel):
    """``p̈ = k1 u − k2 v² − k3``, speed in ``[vmin, vmax]``, ``u ∈ [u_low, u_high]`` (eq. (1))."""

    vmin: Real
    vmax: Real
    k1: Real = 1.0
    k2: Real = 0.0
    k3: Real = 0.0
    u_low: Real
    u_high: Real


class ControlledAgent(_ControlledVehicle):
    """Vehicle 1 (controlled) of a two-agent file, with its conflict interval ``[L1, U1]``."""

    name: Name = "vehicle 1"
    conflict: Pair


class HiddenMode(StrictModel):
    """One hidden mode q of vehicle 2: nominal acceleration ``βq`` (eq. (2))."""

    beta: Real


class ModeTransition(StrictModel):
    """``R(from, event) = to`` (Def. 1)."""

    source: Name = Field(alias="from")
    event: Name
    target: Name = Field(alias="to")


class UncontrolledAgent(StrictModel):
    """Vehicle 2 (hidden modes): ``p̈2 = βq + d``, ``|d| <= d_bar``, speed in ``[vmin, vmax]``."""

    name: Name = "vehicle 2"
    vmin: Real
    vmax: Real
    conflict: Pair
    d_bar: Real
    modes: dict[Name, HiddenMode]
    transitions: tuple[ModeTransition, ...] = ()
    initial_modes: tuple[Name, ...] | None = None


class Agents(StrictModel):
    controlled: ControlledAgent
    uncontrolled: UncontrolledAgent


class EstimateTransition(StrictModel):
    """``R̂(from, event) = to`` (Def. 10); estimates are written as arrays of mode names."""

    source: tuple[Name, ...] = Field(alias="from")
    event: Name
    target: tuple[Name, ...] = Field(alias="to")


class MovingAverageRuleConfig(StrictModel):
    """Detection rule of Sec. VIII: thresholds on ``β(t) = (v2(t) − v2(t − T)) / T``."""

    kind: Literal["moving_average"] = "moving_average"
    window: Real
    thresholds: dict[Name, Real]


class EstimatorConfig(StrictModel):
    modes: tuple[tuple[Name, ...], ...]
    initial: tuple[Name, ...] | None = None
    transitions: tuple[EstimateTransition, ...] = ()
    rule: MovingAverageRuleConfig


class SupervisorConfig(StrictModel):
    dt: Real


class MeasurementConfig(StrictModel):
    """``[measurement]``: error bounds, delays, simulated error policy, envelope (docs/noise.md)."""

    position_error: Annotated[float | tuple[float, ...], BeforeValidator(error_bounds)] = 0.0
    speed_error: Annotated[float | tuple[float, ...], BeforeValidator(error_bounds)] = 0.0
    measurement_delay: Real = 0.0
    actuation_delay: Real = 0.0
    error_policy: Literal["random", "bias", "adversarial"] = "random"
    ignore_errors: bool = False
    envelope: Pair | None = None


class ControlledDriver(StrictModel):
    """Vehicle 1's driver: a constant desired input, or a schedule of ``[time, input]`` pairs."""

    desired_input: Real | None = None
    schedule: tuple[Pair, ...] | None = None


class UncontrolledDriver(StrictModel):
    """Vehicle 2's hidden driver: the mode sequence, its switch times, the disturbance policy."""

    mode_sequence: tuple[Name, ...] | None = None
    switch_times: tuple[Time, ...] = ()
    disturbance: Disturbance = "uniform"


class Drivers(StrictModel):
    controlled: ControlledDriver = ControlledDriver(desired_input=0.0)
    uncontrolled: UncontrolledDriver = UncontrolledDriver()


class RunConfig(StrictModel):
    initial_state: State
    duration: Real = 60.0
    seed: Int = 0
    supervised: Annotated[bool, Field(strict=True)] = True


class CampaignConfig(StrictModel):
    """Monte Carlo settings of ``hmhs evaluate`` (``hmhs.campaign.CampaignSpec``).

    ``distribution`` holds fields of ``hmhs.campaign.EpisodeDistribution`` (episode sampling
    ranges and weights); unset fields keep that class's defaults.
    """

    episodes: Int = 1000
    seed: Int = 0
    chunk_size: Int = 5000
    duration: Real | None = None
    supervisors: Annotated[str | tuple[str, ...], BeforeValidator(supervisor_names)] = "all"
    disturbance_scale: Real = 1.0
    distribution: dict[Name, Any] = {}


class ScenarioFile(StrictModel):
    """Root of a scenario file (see the module docstring and ``docs/scenarios.md``)."""

    name: Name
    description: Name = ""
    agents: Agents
    estimator: EstimatorConfig
    supervisor: SupervisorConfig
    drivers: Drivers = Drivers()
    run: RunConfig
    campaign: CampaignConfig = CampaignConfig()
    measurement: MeasurementConfig | None = None



# --- scene files: one controlled vehicle and N agents (hmhs.scene.Scene) -------------------------


class SceneEgo(_ControlledVehicle):
    """The controlled vehicle of a scene file (its zones are listed per agent)."""

    name: Name = "ego"


class SceneZone(StrictModel):
    """One conflict zone: an interval on the ego's path times one on the agent's path (m)."""

    ego: Pair
    agent: Pair


class SceneAgent(StrictModel):
    """One human-driven agent: its modes form the chain of the table's order (q0 -> q1 -> ...),
    its estimator is Sec. VIII's for that chain (the suffixes {q_j, ...}; event ``y_<suffix>``
    rules out the modes before it) and its moving-average ``thresholds`` name those events."""

    name: Name
    vmin: Real
    vmax: Real
    d_bar: Real
    modes: dict[Name, Real]
    zones: tuple[SceneZone, ...]
    thresholds: dict[Name, Real]
    envelope: Pair | None = None


class SceneSettings(StrictModel):
    dt: Real
    window: Real = 1.0
    family: Literal["constant", "switch-once"] | None = None


class SceneRun(StrictModel):
    initial_state: tuple[Real, ...]
    switch_times: tuple[tuple[Time, ...], ...] = ()
    desired_input: Real = 0.0
    disturbance: Disturbance = "uniform"
    duration: Real = 60.0
    seed: Int = 0


class SceneCampaign(StrictModel):
    episodes: Int = 1000
    seed: Int = 0
    chunk_size: Int = 2000
    duration: Real = 60.0
    supervisors: Annotated[str | tuple[str, ...], BeforeValidator(supervisor_names)] = "all"
    positions: tuple[Pair, ...]
    speeds: tuple[Pair, ...]
    distribution: dict[Name, Any] = {}
    disturbance_scale: Real = 1.0


class SceneFile(StrictModel):
    """Root of a scene file (``[[agents]]``; docs/scenarios.md, "Scene files")."""

    name: Name
    description: Name = ""
    scene: SceneSettings
    ego: SceneEgo
    agents: tuple[SceneAgent, ...]
    run: SceneRun
    campaign: SceneCampaign
    measurement: MeasurementConfig | None = None
