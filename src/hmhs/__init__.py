"""hmhs: safety control of hidden mode hybrid systems (Verma & Del Vecchio).

Pipeline: model -> estimator -> predecessor operators -> capture sets -> supervisor ->
closed-loop simulation and campaigns. See ``docs/architecture.md``.
"""

import os
from typing import TYPE_CHECKING

from hmhs.assumptions import check_equivalence
from hmhs.capture import (
    CaptureResult,
    abstraction,
    algorithm1,
    capture_sets,
    kernel_sets,
    termination_check,
)
from hmhs.errors import (
    ConfigError,
    EstimatorError,
    HmhsError,
    ModelError,
    NonTerminationError,
    SetError,
    StateError,
)
from hmhs.estimator import DetectionRule, Estimator, OnlineEstimate, trivial_estimator
from hmhs.model import EPSILON, HiddenModeSystem
from hmhs.pre.grid import GridPre, GridPreSettings
from hmhs.sets import (
    Box,
    BoxUnion,
    Grid,
    GridSet,
    IntersectionSet,
    Set,
    UnionSet,
    interval_union,
)
from hmhs.simulate import Scenario, SimulationResult, TwoVehicleLoop
from hmhs.supervisor.grid import GridSupervisor

if TYPE_CHECKING:  # hmhs.config imports pydantic, hmhs.campaign dask: loaded on first use only
    from hmhs.campaign import CampaignSpec, EpisodeDistribution, clopper_pearson_upper, run_campaign
    from hmhs.config import SceneModel

__version__ = "0.1.0"

#: Names re-exported from ``hmhs.campaign``, imported on first use (``import hmhs`` stays free of
#: the campaign layer and its dependencies).
_CAMPAIGN = ("CampaignSpec", "EpisodeDistribution", "clopper_pearson_upper", "run_campaign")


def __getattr__(name: str) -> object:
    if name in _CAMPAIGN:
        import hmhs.campaign

        return getattr(hmhs.campaign, name)
    raise AttributeError(f"module 'hmhs' has no attribute {name!r}")


def load_scenario(path: "str | os.PathLike[str]") -> "SceneModel":
    """Read, validate and build a TOML scenario file (``hmhs.config.load``; pydantic loads lazily).

    Every file gives an ``hmhs.config.SceneModel``; a two-agent file the subclass
    ``hmhs.config.ScenarioModel``, which also holds the paper's objects.

    Examples
    --------
    >>> import hmhs
    >>> from hmhs import config
    >>> model = hmhs.load_scenario(config.example_path("intersection"))
    >>> model.name, model.scene.n_agents, type(model).__name__
    ('intersection', 1, 'ScenarioModel')
    """
    from hmhs.config import load

    return load(path)


__all__ = [
    "load_scenario",
    "check_equivalence",
    "GridPre",
    "GridPreSettings",
    "GridSupervisor",
    "ConfigError",
    "EstimatorError",
    "HmhsError",
    "ModelError",
    "NonTerminationError",
    "SetError",
    "StateError",
    "Set",
    "Box",
    "Grid",
    "GridSet",
    "UnionSet",
    "IntersectionSet",
    "BoxUnion",
    "interval_union",
    "EPSILON",
    "HiddenModeSystem",
    "DetectionRule",
    "Estimator",
    "OnlineEstimate",
    "trivial_estimator",
    "CaptureResult",
    "abstraction",
    "algorithm1",
    "capture_sets",
    "kernel_sets",
    "termination_check",
    "Scenario",
    "SimulationResult",
    "TwoVehicleLoop",
    "CampaignSpec",
    "EpisodeDistribution",
    "clopper_pearson_upper",
    "run_campaign",
    "__version__",
]
