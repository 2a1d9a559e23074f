"""An unsignalised four-way intersection: the automated vehicle crosses two lanes of cross traffic
and meets one oncoming left-turner (3 human-driven vehicles, 3 conflict zones).

Geometry (right-hand traffic, metres, the junction centred at the origin, two roads of two lanes
of width ``LANE = 3.5`` m; every path coordinate is the position of the vehicle's front):

- ``ego`` (automated, controlled) drives north in the lane x = +1.75, path coordinate
  ``s = y + 100``;
- ``eastbound`` (cross traffic from the west, near lane y = −1.75), ``s = x + 100``;
- ``westbound`` (cross traffic from the east, far lane y = +1.75), ``s = 100 − x``;
- ``left-turner`` (oncoming, from the north in the lane x = −1.75) turns left into the eastbound
  lane of the east road: straight to y = 7 (the junction edge), a quarter circle of radius 8.75 m
  centred at (7, 7), then straight east.

Every vehicle is a 4.5 m x 1.8 m rectangle (:data:`LENGTH`, :data:`WIDTH`). The conflict zone
of each agent is derived from this geometry, not chosen (:func:`derive_zone`): the set of path
coordinates ``(s_ego, s_agent)`` at which the two rectangles overlap, bounded by a box
``ConflictZone(ego=(lo, hi), agent=(lo, hi))`` and widened by one grid step each side (the set
is scanned on a grid of ``ZONE_STEP``; a point of the set lies within one step of a grid point
of it, so the widened box contains the whole set). The numbers shipped in ``four-way.toml``
are these boxes rounded outwards to 0.1 m (``tests/test_scene_campaign.py`` recomputes them).

Drivers: each human driver has the paper's hidden modes a (accelerate), c (coast), b (brake) on
the chain a -> c -> b with the estimator of Sec. VIII and its moving-average events; the cross
traffic drives up to 14 m/s (50 km/h), the left-turner up to 10 m/s; nobody drives slower than
1 m/s (a human driver that stops in the junction would block it forever: see docs/scenarios.md).
The automated vehicle can stop (``vmin = 0``), brakes at up to 3 m/s² and accelerates at up to
1.5 m/s².
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from hmhs.geometry import overlap_grid, zone_box

#: Lane width (m), vehicle length and width (m).
LANE: float = 3.5
LENGTH: float = 4.5
WIDTH: float = 1.8
#: Distance (m) of every path's start from the junction centre.
APPROACH: float = 100.0
#: Grid step (m) of the zone derivation.
ZONE_STEP: float = 0.05
AGENTS: tuple[str, str, str] = ("eastbound", "westbound", "left-turner")


def lanes() -> tuple[Any, ...]:
    """The four paths as ``hmhs.plot.Lane`` (ego first, then the agents in scene order)."""
    from hmhs.plot import Lane

    h = 0.5 * LANE
    size = {"length": LENGTH, "width": WIDTH}
    far = 2 * APPROACH + 100.0
    edge = 2 * LANE  # the junction box is |x|, |y| <= 7 m
    radius = edge + h  # from x = -1.75 (southbound lane) to y = -1.75 (eastbound lane)
    return (
        Lane.straight("ego", (h, -APPROACH), 90.0, 0.0, far, **size),
        Lane.straight("eastbound", (-APPROACH, -h), 0.0, 0.0, far, **size),
        Lane.straight("westbound", (APPROACH, h), 180.0, 0.0, far, **size),
        Lane.turn("left-turner", (-h, APPROACH), 270.0, 0.0, APPROACH - edge, radius, 90.0,
                  APPROACH + 100.0, **size),
    )


def derive_zone(agent: int, step: float = ZONE_STEP) -> tuple[tuple[float, float], tuple[float, float]]:
    """The conflict zone of agent ``agent`` (0, 1, 2) from the geometry (module docstring).

    Returns ``((ego_lo, ego_hi), (agent_lo, agent_hi))``: the bounding box of the path
    coordinates at which the two rectangles overlap, widened by ``step`` on every side.
    """
    paths = lanes()
    ego, other = paths[0], paths[1 + agent]
    # the overlap set lies where both fronts are within LENGTH + the junction of the centre
    reach = 2 * LANE + LENGTH + LANE
    s_e = np.arange(APPROACH - reach, APPROACH + reach, step)
    s_a = np.arange(APPROACH - reach - 15.0, APPROACH + reach + 15.0, step)
    size = (LENGTH, WIDTH, 0.0)  # path coordinates are the fronts
    hit = overlap_grid(ego.pose, other.pose, s_e, s_a, size, size)
    try:
        return zone_box(hit, s_e, s_a, step)
    except ValueError:
        raise ValueError(f"agent {agent}: the paths never overlap") from None  # geometry bug, not input


def roadmap() -> Any:
    """Top-down geometry for ``hmhs.plot.plot_topdown`` (window ±45 m around the junction)."""
    from hmhs.plot import RoadMap

    return RoadMap(lanes(), LANE, (-45.0, 45.0, -45.0, 45.0))


@lru_cache(maxsize=2)
def model() -> Any:
    """The shipped scene file ``four-way.toml`` (``hmhs.config.SceneModel``): the one place the
    scene's numbers, its default run and its campaign settings live."""
    from hmhs import config

    return config.load(config.example_path("four-way"))


def scene() -> Any:
    """The four-way scene (``hmhs.scene.Scene``, N = 3, 3 conflict zones)."""
    return model().scene


def campaign_model() -> Any:
    """The scene with the campaign's initial-state boxes (``hmhs.campaign.core.CampaignScene``)."""
    return model().campaign_model()


def default_scenario(duration: float | None = None, seed: int | None = None) -> Any:
    """The default run of ``hmhs run four-way`` (the file's ``[run]``)."""
    return model().scenario(duration=duration, seed=seed)
