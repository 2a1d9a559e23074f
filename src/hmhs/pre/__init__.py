"""Predecessor operators ``pre(modes, target) -> Set`` (Def. 17); see docs/architecture.md."""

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
    "LongitudinalDynamics",
    "OrderCaptureSet",
    "OrderPreSet",
    "TwoAgentGame",
    "advance",
    "occupancy_window",
    "order_pre",
    "order_pre_operator",
]
