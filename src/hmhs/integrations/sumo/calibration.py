"""Hidden modes of SUMO's drivers, calibrated from their vehicle types' parameters.

Every foe of the four-way scene is driven by SUMO (Krauss car following, ballistic position
update, step ``dt``); its type is drawn at random and hidden from the automated vehicle. The
scene gives each foe two hidden modes with acceleration bands ``[β_q − d̄, β_q + d̄]``:

``go``
    The driver proceeds through the junction (a driver with the gap, or one who ignores the right
    of way). Krauss, unobstructed: ``v' = max(v − b·dt, min(v + a·dt, v_max) − σ·a·dt·ξ)``,
    ``ξ ∈ [0, 1)`` (dawdling; SUMO's ``dawdle2`` uses ``min(v, a)`` instead of ``a`` at low speed,
    which is smaller). So every step's acceleration ``(v' − v)/dt`` lies in ``[−σ·a, a]``, and is
    0 when saturated at ``v_max``. Over the types that can drive the route:
    ``band_go = [−max σ·a, max a]``.
``yield``
    The driver brakes to stop at the stop line (SUMO's junction model; Krauss brakes with at most
    the type's ``decel`` b). The band keeps the width ``2 d̄`` of ``go`` and its bottom at the
    largest ``decel``: ``band_yield = [−max b, −max b + 2 d̄]``. Its top must be negative
    (checked: ``ModelError`` otherwise): a driver in ``yield`` then stops within
    ``v² / (2 |top|)``, which is how the scene learns that it will not reach the conflict zone.

Hence ``d̄ = (max a + max σ·a) / 2``, ``β_go = (max a − max σ·a) / 2``, ``β_yield = −max b + d̄``;
transitions ``go → yield`` (a driver decides to yield; yield is absorbing while the conflict is
open: re-accelerating before the automated vehicle has passed is outside the model).
Speeds: ``v_min = 0`` (SUMO's drivers stop), ``v_max`` = the route's largest lane speed × the
largest ``speedFactor`` (``speedDev`` must be 0: with a speed distribution the maximum is not a
parameter). ``tau`` (the desired time headway) matters only behind a leader; each route carries
one foe per episode, so it does not enter the bands. ``emergencyDecel`` is SUMO's physical limit:
the **envelope** ``[−max emergencyDecel, max a]`` for drivers outside the modes (hmhs.monitor).

What is not in the modes, and is reported by the monitor when it happens (never hidden):
emergency braking harder than ``decel``; a yielding driver re-accelerating (SUMO's gap acceptance
and impatience) before the automated vehicle has cleared the zone; gentle braking above the
``yield`` top after the estimate has isolated ``yield``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from hmhs.errors import ModelError, field_error

__all__ = [
    "AgentCalibration",
    "FOE_TYPES",
    "VehicleType",
    "calibrate",
    "read_vtypes",
]

#: Foe vehicle types of the shipped route file, and whether each yields to the major road.
FOE_TYPES: dict[str, str] = {
    "calm_yield": "yields",
    "brisk_yield": "yields",
    "impatient": "yields at first, then accepts ever smaller gaps; ignores right of way w.p. 0.3/step",
    "ignore_foe": "ignores the right of way",
}

_REQUIRED = ("length", "width", "accel", "decel", "emergencyDecel", "sigma", "tau", "speedFactor", "speedDev")


@dataclass(frozen=True)
class VehicleType:
    """The SUMO ``vType`` attributes the calibration uses (SUMO's names and units)."""

    id: str
    length: float
    width: float
    accel: float
    decel: float
    emergencyDecel: float
    sigma: float
    tau: float
    speedFactor: float
    speedDev: float
    jm: Mapping[str, float]


def read_vtypes(route_file: str | Path) -> dict[str, VehicleType]:
    """Read the ``vType`` elements of a SUMO route file (every attribute of ``_REQUIRED`` given).

    Raises
    ------
    ModelError
        An attribute is missing or not a finite number.
    """
    out: dict[str, VehicleType] = {}
    for el in ET.parse(route_file).getroot().iter("vType"):
        vid = el.get("id")
        vals: dict[str, float] = {}
        for name in _REQUIRED:
            raw = el.get(name)
            try:
                value = float(raw)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise field_error(
                    ModelError, f"vType {vid}.{name}", "must be given as a number", raw
                ) from None
            if not math.isfinite(value):
                raise field_error(ModelError, f"vType {vid}.{name}", "must be finite", raw)
            vals[name] = value
        jm = {k: float(v) for k, v in el.attrib.items() if k.startswith("jm") or k == "impatience"}
        out[vid] = VehicleType(id=vid, jm=jm, **vals)
    return out


@dataclass(frozen=True)
class AgentCalibration:
    """Modes, disturbance bound and speed range of one foe, from the types that may drive it."""

    types: tuple[str, ...]
    beta: dict[str, float]
    d_bar: float
    vmin: float
    vmax: float
    envelope: tuple[float, float]
    length: float
    width: float

    def band(self, mode: str) -> tuple[float, float]:
        """Acceleration band ``[β_q − d̄, β_q + d̄]`` of ``mode``."""
        b = self.beta[mode]
        return (b - self.d_bar, b + self.d_bar)


def calibrate(types: Iterable[VehicleType], lane_speed: float) -> AgentCalibration:
    """Calibrate a foe's modes from the vehicle types that may drive it (module docstring).

    Parameters
    ----------
    types : iterable of VehicleType
    lane_speed : float
        The largest lane speed limit (m/s) on the foe's route.

    Raises
    ------
    ModelError
        No type; a ``speedDev`` other than 0; types of different sizes; or a ``yield`` band whose
        top is not negative (the largest ``decel`` is not above ``max a + max σ·a``).
    """
    types = tuple(types)
    if not types:
        raise field_error(ModelError, "types", "must name at least one vehicle type", types)
    for t in types:
        if t.speedDev != 0:
            raise field_error(
                ModelError, f"vType {t.id}.speedDev", "must be 0 (v_max from speedFactor)", t.speedDev
            )
        for name in ("accel", "decel", "emergencyDecel"):
            if not getattr(t, name) > 0:
                raise field_error(ModelError, f"vType {t.id}.{name}", "must be > 0", getattr(t, name))
        if not 0 <= t.sigma <= 1:
            raise field_error(ModelError, f"vType {t.id}.sigma", "must be in [0, 1]", t.sigma)
    sizes = {(t.length, t.width) for t in types}
    if len(sizes) != 1:
        raise field_error(ModelError, "types", "must share one length and width (one conflict zone)", sizes)
    a_max = max(t.accel for t in types)
    dawdle = max(t.sigma * t.accel for t in types)
    b_max = max(t.decel for t in types)
    d_bar = 0.5 * (a_max + dawdle)
    beta_go = 0.5 * (a_max - dawdle)
    beta_yield = -b_max + d_bar
    if not beta_yield + d_bar < 0:
        raise field_error(
            ModelError, "types", f"largest decel must exceed max accel + max sigma*accel = {2 * d_bar!r} "
            "(the yield band must be all braking)", b_max,
        )
    (length, width), = sizes
    return AgentCalibration(
        types=tuple(t.id for t in types),
        beta={"go": beta_go, "yield": beta_yield},
        d_bar=d_bar,
        vmin=0.0,
        vmax=lane_speed * max(t.speedFactor for t in types),
        envelope=(-max(t.emergencyDecel for t in types), a_max),
        length=length,
        width=width,
    )
