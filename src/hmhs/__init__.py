"""hmhs: safety control of hidden mode hybrid systems (Verma & Del Vecchio).

Pipeline: model -> estimator -> predecessor operators -> capture sets -> supervisor ->
closed-loop simulation and campaigns. See ``docs/architecture.md``.
"""

from hmhs.errors import (
    ConfigError,
    EstimatorError,
    HmhsError,
    ModelError,
    NonTerminationError,
    SetError,
    StateError,
)
from hmhs.sets import Box, Grid, GridSet, IntersectionSet, Set, UnionSet

__version__ = "0.1.0"

__all__ = [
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
    "__version__",
]
