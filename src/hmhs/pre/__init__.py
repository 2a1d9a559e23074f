"""Predecessor operators ``pre(modes, target) -> Set`` (Def. 17); see docs/architecture.md."""

from hmhs.pre.grid import GridPre, GridPreSettings, grid_pre, grid_pre_operator
from hmhs.pre.order import (
    LongitudinalDynamics,
    OrderCaptureSet,
    OrderPreSet,
    TwoAgentGame,
    advance,
    occupancy_window,
    order_pre,
    order_pre_operator,
)

__all__ = [
    "GridPre",
    "GridPreSettings",
    "grid_pre",
    "grid_pre_operator",
    "LongitudinalDynamics",
    "OrderCaptureSet",
    "OrderPreSet",
    "TwoAgentGame",
    "advance",
    "occupancy_window",
    "order_pre",
    "order_pre_operator",
]
