"""hmhs around Gymnasium / highway-env (``pip install 'hmhs[gym]'``); see docs/gymnasium.md.

:class:`SafetyShield` wraps an ``intersection-v2``-like environment (v0, v1 and v2) and filters
the agent's longitudinal actions with a least-restrictive supervisor built from the lane geometry
(:mod:`.geometry`), the environment's own driver model (:mod:`.calibration`), the other drivers'
routes estimated from what a sensor sees (:mod:`.intent`) and exact plans in the environment's
sampled time (:mod:`.plans`).
"""

from hmhs.integrations.gymnasium.calibration import DriverBand, driver_band
from hmhs.integrations.gymnasium.geometry import Path, ZoneMargins, conflict_boxes
from hmhs.integrations.gymnasium.shield import SafetyShield, ShieldSettings

__all__ = [
    "DriverBand",
    "Path",
    "SafetyShield",
    "ShieldSettings",
    "ZoneMargins",
    "conflict_boxes",
    "driver_band",
]
