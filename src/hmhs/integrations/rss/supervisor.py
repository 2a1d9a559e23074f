"""Responsibility-Sensitive Safety (RSS) as a supervisor of an :class:`hmhs.scene.Scene`.

The supervisor computes RSS's proper response with the ``ad_rss`` library (``ad-rss`` 5.0,
``ad::rss::core::RssCheck::calculateProperResponse``) and clips the driver's desired input to the
longitudinal acceleration range the response allows. It has the interface of the scene's own
supervisor (:class:`hmhs.supervisor.plans.PlanSupervisor`): ``decide(estimate, x, u_desired)``
and ``decide_batch(estimate_index, states, u_desired)``; the estimate is accepted and ignored
(RSS does not estimate intent: that is the difference this comparison measures).

Geometry: scene -> RSS world model
----------------------------------
Every conflict zone ``Z0 × Z`` of agent ``i`` becomes one RSS *intersection constellation*
(``IntersectionSamePriority`` unless a priority is given, see below). A zone holds the path
coordinates of the vehicles' fronts at which the two vehicles overlap, so the intersection
area on each path is exactly the zone's interval: each vehicle's road is three road segments
of one lane each, ``Normal`` up to the zone's entry ``lo``, ``Intersection`` of length
``hi − lo``, ``Normal`` after it, and the vehicle occupies the point of its front (by default). RSS then
sees ``distance_to_enter_intersection = max(0, lo − p)`` and ``distance_to_leave_intersection
= hi − p`` for both vehicles, and the vehicles collide in the model exactly when both are
inside at once. A zone that either vehicle has left (``p > hi``) cannot be the place of a
collision any more and gives no constellation (RSS integrations drop vehicles that have left
the intersecting area the same way). Each zone has its own RSS object id, so two zones of
one agent are two constellations and are not merged.

The scene's model has conflict zones only (every pair of paths meets in zones: no shared lane,
no car following), so every constellation is an intersection constellation; RSS's
same-direction and opposite-direction constellations have no counterpart in a scene. With
``vehicle_length`` ``L > 0`` the vehicles are handed to RSS as ``[p − L, p]`` and the
intersection area as ``[lo, hi − L]`` (the distances to enter and to leave stay the same).

Priority: ``"same"`` (``IntersectionSamePriority``: neither has the right of way, safe while
either can still stop before the intersection; the default, since a scene carries no right of
way and its human drivers do not yield to the controlled vehicle), ``"ego"``
(``IntersectionEgoHasPriority``) or ``"object"`` (``IntersectionObjectHasPriority``), per agent.

Parameters: chosen from the bounds hmhs uses
--------------------------------------------
:func:`scene_dynamics` maps every RSS parameter to the scene's numbers (accelerations in m/s²
along the path; the ego's acceleration is ``k1 u − k2 v² − k3``, an agent's ``β_q + d``):

- ``response_time``: ego ``dt`` (the supervisor holds a decision for one sampling period);
  agent ``dt`` (it is observed once per sample; ``other_response_time`` overrides it);
- ``alpha_lon.accel_max``: ego ``k1 u_H − k3 − k2 vmin²`` (its largest acceleration); agent
  ``max β + d̄`` over ``Reach(q̄o)`` (the top of the band hmhs's supervisor assumes before any
  detection);
- ``alpha_lon.brake_max``: ego ``k1 u_L − k3 − k2 vmax²`` (its hardest braking); agent
  ``β_b − d̄``, the bottom of the band of its braking mode ``b`` (the lowest-β mode of
  ``Reach(q̄o)``), or the bottom of its physical envelope when that is lower;
- ``alpha_lon.brake_min``: ego ``k1 u_L − k3 − k2 vmin²`` (the braking ``u_L`` guarantees:
  RSS's response is to brake with ``u_L``, as hmhs's overrides do); agent ``β_b + d̄`` (the
  weakest deceleration of its braking mode: what it is guaranteed to do when it brakes);
- ``alpha_lon.brake_min_correct``: ``brake_min`` (used only for oncoming traffic on one lane);
- ``max_speed_on_acceleration``: the vehicle's ``vmax``;
- ``alpha_lat.accel_max`` 0 (scene vehicles keep their paths: no lateral motion) and
  ``alpha_lat.brake_min`` = ``alpha_lon.brake_min`` (irrelevant with zero lateral speed and
  acceleration; RSS needs a negative value);
- ``lateral_fluctuation_margin`` and ``min_longitudinal_safety_distance``: 0.

``brake_min`` must be negative (RSS's model needs a guaranteed deceleration): a scene whose
braking mode can still accelerate (``β_b + d̄ >= 0``) is refused with a :class:`ConfigError`.
RSS plans braking to a standstill; a vehicle with ``vmin > 0`` cannot stop, which RSS does not
know (hmhs's capture sets do): the documentation (docs/rss.md) lists what this costs.

The restriction: RSS returns a longitudinal acceleration range ``[a_lo, a_hi]`` (``a_hi`` is
``accel_max`` when safe, ``brake_min`` when the response is to brake). At the current speed
``v`` the input giving acceleration ``a`` is ``(a + k2 v² + k3) / k1``, so the applied input is
``u = clip(u_d, (a_lo + k2 v² + k3)/k1, (a_hi + k2 v² + k3)/k1)``, then clipped to
``[u_L, u_H]``; the decision is an override when ``u != u_d``.

RSS is stateful (an intersection constellation remembers the last safe state to assign
responsibility), so each episode has its own ``RssCheck`` and a time index that advances with
each decision: :meth:`RssSupervisor.reset` starts new episodes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, StateError, field_error

__all__ = [
    "PRIORITIES",
    "ConstellationState",
    "RssBounds",
    "RssRestriction",
    "RssSupervisor",
    "RssWorld",
    "ad_rss",
    "scene_decider",
    "scene_dynamics",
]

#: Priority names per agent -> RSS intersection constellation types.
PRIORITIES: tuple[str, ...] = ("same", "ego", "object")

#: Lane width (m) of the roads handed to RSS: only the lateral position inside the lane uses it,
#: and intersection constellations assume lateral overlap whatever it is.
LANE_WIDTH: float = 3.5
#: Length (m) of the road before and after each intersection area: farther vehicles are placed
#: at its start (closer than they are: conservative), far beyond any RSS stopping distance here.
APPROACH: float = 10_000.0


def ad_rss() -> Any:
    """The ``ad_rss`` module (the ``rss`` extra, imported when this module is), its log off.

    Raises
    ------
    ModuleNotFoundError
        ``ad_rss`` is not installed (``pip install 'hmhs[rss]'``).
    """
    import warnings

    try:
        with warnings.catch_warnings():
            # the binding registers a vector converter that ad_physics registered already
            warnings.simplefilter("ignore", RuntimeWarning)
            import ad_rss as ad
    except ImportError as exc:
        raise ModuleNotFoundError(
            "the rss supervisor needs the ad-rss library: pip install 'hmhs[rss]'", name="ad_rss"
        ) from exc
    # the library logs every dangerous state at level info on stdout; library code prints nothing
    ad.rss.core.setLogLevel("off")
    return ad


ad_rss()  # without the extra, importing this module fails with the line naming it


@dataclasses.dataclass(frozen=True)
class RssBounds:
    """The RSS dynamics of one road user (``ad::rss::world::RssDynamics``), SI units.

    Parameters
    ----------
    response_time : float
        ``ρ`` (s), in (0, 10].
    accel_max : float
        Largest longitudinal acceleration during the response time (>= 0).
    brake_min : float
        Weakest deceleration of the proper response (< 0).
    brake_max : float
        Hardest deceleration (``<= brake_min``).
    brake_min_correct : float
        Weakest deceleration of a vehicle in its correct lane facing oncoming traffic
        (``brake_min <= brake_min_correct < 0``).
    max_speed : float
        ``max_speed_on_acceleration`` (m/s).
    lat_accel_max, lat_brake_min : float
        Lateral acceleration bound (>= 0) and lateral braking (< 0).

    Examples
    --------
    >>> RssBounds(0.1, 1.5, -3.0, -3.0, -3.0, 14.0).brake_min
    -3.0
    """

    response_time: float
    accel_max: float
    brake_min: float
    brake_max: float
    brake_min_correct: float
    max_speed: float
    lat_accel_max: float = 0.0
    lat_brake_min: float = -1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = float(getattr(self, f.name))
            if not math.isfinite(v):
                raise field_error(ConfigError, f"rss.{f.name}", "must be finite", v)
            object.__setattr__(self, f.name, v)
        if not 0.0 < self.response_time <= 10.0:
            raise field_error(ConfigError, "rss.response_time", "must lie in (0, 10] s", self.response_time)
        if not 0.0 <= self.accel_max <= 100.0:
            raise field_error(ConfigError, "rss.accel_max", "must lie in [0, 100]", self.accel_max)
        if not -100.0 <= self.brake_max <= self.brake_min <= self.brake_min_correct < 0.0:
            raise field_error(ConfigError, "rss.brake_min",
                              "must satisfy -100 <= brake_max <= brake_min <= brake_min_correct < 0",
                              (self.brake_max, self.brake_min, self.brake_min_correct))
        if self.max_speed <= 0.0:
            raise field_error(ConfigError, "rss.max_speed", "must be > 0", self.max_speed)
        if not (0.0 <= self.lat_accel_max <= 100.0 and -100.0 <= self.lat_brake_min < 0.0):
            raise field_error(ConfigError, "rss.lat_brake_min",
                              "must satisfy 0 <= lat_accel_max <= 100, -100 <= lat_brake_min < 0",
                              (self.lat_accel_max, self.lat_brake_min))

    def to_dict(self) -> dict[str, float]:
        """JSON-ready fields."""
        return dataclasses.asdict(self)


def scene_dynamics(scene: Any, *, ego_response_time: float | None = None,
                   other_response_time: float | None = None) -> tuple[RssBounds, tuple[RssBounds, ...]]:
    """RSS dynamics of the controlled vehicle and of every agent from the scene's bounds
    (the table of the module docstring).

    Parameters
    ----------
    scene : hmhs.scene.Scene
    ego_response_time, other_response_time : float, optional
        Response times (s); default ``scene.dt`` each.

    Returns
    -------
    (RssBounds, tuple of RssBounds)
        The controlled vehicle's, then one per agent in scene order.

    Raises
    ------
    ConfigError
        A vehicle without a guaranteed deceleration (``brake_min >= 0``).

    Examples
    --------
    >>> from hmhs.kinematics import LongitudinalDynamics
    >>> from hmhs.scene import Agent, ConflictZone, Mode, Scene
    >>> human = Agent("cross", LongitudinalDynamics(vmin=1.0, vmax=14.0),
    ...               modes=(Mode("a", 0.6), Mode("c", 0.0), Mode("b", -0.6)), d_bar=0.4,
    ...               zones=(ConflictZone(ego=(100.0, 106.4), agent=(50.0, 56.4)),))
    >>> scene = Scene(ego=LongitudinalDynamics(vmin=0.0, vmax=14.0), u_bounds=(-3.0, 1.5),
    ...               agents=(human,), dt=0.1)
    >>> ego, agents = scene_dynamics(scene)
    >>> (ego.accel_max, ego.brake_min, ego.response_time)
    (1.5, -3.0, 0.1)
    >>> a = agents[0]                                 # β ∈ {0.6, 0, -0.6}, d̄ = 0.4
    >>> (a.accel_max, round(a.brake_min, 12), a.brake_max)
    (1.0, -0.2, -1.0)
    """
    dt = float(scene.dt)
    rho_e = dt if ego_response_time is None else float(ego_response_time)
    rho_o = dt if other_response_time is None else float(other_response_time)
    e = scene.ego
    u_lo, u_hi = (float(b) for b in scene.u_bounds)
    accel = max(0.0, e.k1 * u_hi - e.k3 - e.k2 * e.vmin ** 2)
    b_min = e.k1 * u_lo - e.k3 - e.k2 * e.vmin ** 2
    b_max = e.k1 * u_lo - e.k3 - e.k2 * e.vmax ** 2
    if b_min >= 0.0:
        raise field_error(ConfigError, "ego.u_low", "must give a deceleration for RSS's brake_min "
                          "(k1 u_L - k3 - k2 vmin^2 < 0)", b_min)
    ego = RssBounds(rho_e, accel, b_min, b_max, b_min, e.vmax, 0.0, b_min)
    out = []
    for a, system in zip(scene.agents, scene.systems, strict=True):
        d = a.dynamics
        # the modes the agent can be in (Reach(q̄o)): what hmhs's supervisor assumes at the start
        reach = system.reach(set(a.initial_modes if a.initial_modes is not None else a.mode_names))
        modes = [m for m in a.modes if m.name in reach]
        lo, hi = a.accel_bounds([m.name for m in modes])
        brake = min(modes, key=lambda m: m.beta)  # the braking mode
        # accelerations are k1 (β + d) - k2 v² - k3 (pure accelerations: k1 = 1, k2 = k3 = 0)
        top = max(0.0, d.k1 * hi - d.k3 - d.k2 * d.vmin ** 2)
        weakest = d.k1 * (brake.beta + a.d_bar) - d.k3 - d.k2 * d.vmin ** 2
        floor = brake.beta - a.d_bar if a.envelope is None else min(a.envelope[0], brake.beta - a.d_bar)
        hardest = d.k1 * floor - d.k3 - d.k2 * d.vmax ** 2
        if weakest >= 0.0:
            raise field_error(ConfigError, f"agents[{a.name!r}].modes",
                              f"the braking mode {brake.name!r} must decelerate for RSS's brake_min "
                              f"(beta + d_bar < 0)", weakest)
        out.append(RssBounds(rho_o, top, weakest, min(hardest, weakest), weakest, d.vmax, 0.0, weakest))
    return ego, tuple(out)


@dataclasses.dataclass(frozen=True)
class RssRestriction:
    """One proper response: the longitudinal acceleration range and the input range it allows.

    Attributes
    ----------
    accel_low, accel_high : float
        ``acceleration_restrictions.longitudinal_range`` (m/s²).
    u_low, u_high : float
        The inputs giving these accelerations at the current speed, within ``[u_L, u_H]``.
    is_safe : bool
        RSS's verdict (no dangerous constellation).
    constellations : int
        Constellations handed to RSS (zones neither vehicle has left).
    dangerous : tuple of int
        Zone indices (``scene.zones`` order) of the dangerous constellations.
    states : tuple of ConstellationState
        RSS's state of every constellation handed to it.
    """

    accel_low: float
    accel_high: float
    u_low: float
    u_high: float
    is_safe: bool
    constellations: int
    dangerous: tuple[int, ...]
    states: tuple[ConstellationState, ...] = ()


@dataclasses.dataclass(frozen=True)
class ConstellationState:
    """RSS's longitudinal state of one constellation (``RssState.longitudinal_state``).

    Attributes
    ----------
    zone : int
        Zone index (``scene.zones`` order).
    is_safe : bool
    response : str
        ``None`` or ``BrakeMin`` (the longitudinal response name).
    evaluator : str
        Which rule decided (``IntersectionOtherPriorityEgoAbleToStop``,
        ``IntersectionEgoInFront``, ``IntersectionOtherInFront``, ``IntersectionOverlap``, ...).
    safe_distance, current_distance : float
        The rule's safe and current distances (m).
    """

    zone: int
    is_safe: bool
    response: str
    evaluator: str
    safe_distance: float
    current_distance: float


def _dynamics(ad: Any, b: RssBounds) -> Any:
    phys = ad.physics
    dyn = ad.rss.world.RssDynamics()
    dyn.response_time = phys.Duration(b.response_time)
    dyn.max_speed_on_acceleration = phys.Speed(b.max_speed)
    dyn.alpha_lon.accel_max = phys.Acceleration(b.accel_max)
    dyn.alpha_lon.brake_max = phys.Acceleration(b.brake_max)
    dyn.alpha_lon.brake_min = phys.Acceleration(b.brake_min)
    dyn.alpha_lon.brake_min_correct = phys.Acceleration(b.brake_min_correct)
    dyn.alpha_lat.accel_max = phys.Acceleration(b.lat_accel_max)
    dyn.alpha_lat.brake_min = phys.Acceleration(b.lat_brake_min)
    dyn.lateral_fluctuation_margin = phys.Distance(0.0)
    dyn.min_longitudinal_safety_distance = phys.Distance(0.0)
    # only unstructured (free-space) constellations use these; RSS checks their ranges anyway
    st = dyn.unstructured_settings
    st.pedestrian_turning_radius = phys.Distance(2.0)
    st.drive_away_max_angle = phys.Angle(2.4)
    st.vehicle_yaw_rate_change = phys.AngularAcceleration(0.3)
    st.vehicle_min_radius = phys.Distance(3.5)
    st.vehicle_trajectory_calculation_step = phys.Duration(0.2)
    dyn.unstructured_settings = st
    return dyn


class RssWorld:
    """Builds ``ad_rss`` world models of one-lane roads crossing in intersection areas
    (the geometry of the module docstring), shared by the scene supervisor and integrations.

    Parameters
    ----------
    ego : RssBounds
        The controlled vehicle's dynamics (also the world model's default ego dynamics).

    Examples
    --------
    >>> w = RssWorld(RssBounds(0.1, 1.5, -3.0, -3.0, -3.0, 14.0))
    >>> b = RssBounds(0.1, 1.0, -0.2, -1.0, -0.2, 14.0)
    >>> wm = w.world_model(1, [w.intersection(1, (0.0, 10.0), (40.0, 46.0), (5.0, 10.0),
    ...                                         (40.0, 46.0), b, "same")])
    >>> len(wm.constellations)
    1
    """

    def __init__(self, ego: RssBounds) -> None:
        self.ad = ad_rss()
        self.ego_bounds = ego
        self.ego_dyn = _dynamics(self.ad, ego)
        self._dyn: dict[RssBounds, Any] = {}
        w = self.ad.rss.world
        phys = self.ad.physics
        self._roads: dict[Any, Any] = {}
        self._ego_type, self._other_type = w.ObjectType.EgoVehicle, w.ObjectType.OtherVehicle
        self._zero_speed = phys.Speed(0.0)
        lat = self.ad.physics.ParametricRange()
        lat.minimum = phys.ParametricValue(0.4)
        lat.maximum = phys.ParametricValue(0.6)
        self._lat = lat
        # the unstructured (free-space) state: RSS checks its ranges, structured checks ignore it
        st = w.ObjectState()
        st.yaw = phys.Angle(0.0)
        st.dimension.length = phys.Distance(4.5)
        st.dimension.width = phys.Distance(1.8)
        st.yaw_rate = phys.AngularVelocity(0.0)
        st.center_point.x = phys.Distance(0.0)
        st.center_point.y = phys.Distance(0.0)
        st.speed_range.minimum = phys.Speed(0.0)
        st.speed_range.maximum = phys.Speed(100.0)
        st.steering_angle = phys.Angle(0.0)
        self._state = st
        self._types = {"same": w.ConstellationType.IntersectionSamePriority,
                       "ego": w.ConstellationType.IntersectionEgoHasPriority,
                       "object": w.ConstellationType.IntersectionObjectHasPriority}

    def dynamics(self, b: RssBounds) -> Any:
        """The ``RssDynamics`` of ``b`` (cached)."""
        d = self._dyn.get(b)
        if d is None:
            d = self._dyn[b] = _dynamics(self.ad, b)
        return d

    def _lane(self, seg_id: int, length: float, intersection: bool) -> Any:
        w, phys = self.ad.rss.world, self.ad.physics
        lane = w.LaneSegment()
        lane.id = seg_id
        lane.length.minimum = phys.Distance(length)
        lane.length.maximum = phys.Distance(length)
        lane.width.minimum = phys.Distance(LANE_WIDTH)
        lane.width.maximum = phys.Distance(LANE_WIDTH)
        lane.driving_direction = w.LaneDrivingDirection.Positive
        road = w.RoadSegment()
        road.type = w.RoadSegmentType.Intersection if intersection else w.RoadSegmentType.Normal
        road.lane_segments.append(lane)
        return road

    def road(self, first_id: int, zone: tuple[float, float], length: float = 0.0
             ) -> tuple[Any, tuple[float, ...]]:
        """A one-lane road for the conflict zone ``zone`` (front positions) of a vehicle of
        ``length`` m: segment ids ``first_id`` .. ``first_id + 2``, ``Normal`` for
        :data:`APPROACH` m, ``Intersection`` ``[lo, hi − length]`` (where the body overlaps the
        other path), ``Normal``; and the path coordinates of the segment borders (cached)."""
        key = (first_id, zone, length)
        hit = self._roads.get(key)
        if hit is None:
            lo, hi = zone
            if not 0.0 <= length < hi - lo:
                raise field_error(ConfigError, "rss.vehicle_length",
                                  f"must lie in [0, {hi - lo!r}) (the zone's length on the path)", length)
            edges = (lo - APPROACH, lo, hi - length, hi - length + APPROACH)
            area = self.ad.rss.world.RoadArea()
            for j in range(3):
                area.append(self._lane(first_id + j, edges[j + 1] - edges[j], j == 1))
            hit = self._roads[key] = (area, edges)
        return hit

    def vehicle(self, object_id: int, ego: bool, p: float, v: float, first_id: int,
                edges: tuple[float, ...], length: float = 0.0) -> Any:
        """The ``Object`` whose front is at path coordinate ``p`` and rear at ``p − length``
        (clamped to the road ``edges`` of :meth:`road`; one occupied region per segment it
        touches) with speed ``v``."""
        w, phys = self.ad.rss.world, self.ad.physics
        front = min(max(p, edges[0]), edges[3])
        rear = min(max(p - length, edges[0]), front)
        obj = w.Object()
        obj.object_id = object_id
        obj.object_type = self._ego_type if ego else self._other_type
        for j in range(3):
            a, b = edges[j], edges[j + 1]
            lo, hi = max(rear, a), min(front, b)
            if lo > hi or (lo == hi and j > 0 and lo == a and rear < a):
                continue  # not on this segment (a point on a border counts once)
            region = w.OccupiedRegion()
            region.segment_id = first_id + j
            region.lon_range.minimum = phys.ParametricValue(min(1.0, max(0.0, (lo - a) / (b - a))))
            region.lon_range.maximum = phys.ParametricValue(min(1.0, max(0.0, (hi - a) / (b - a))))
            region.lat_range = self._lat
            obj.occupied_regions.append(region)
            if length == 0.0:
                break
        vel = w.Velocity()
        speed = phys.Speed(v)
        vel.speed_lon_min = speed
        vel.speed_lon_max = speed
        vel.speed_lat_min = self._zero_speed
        vel.speed_lat_max = self._zero_speed
        obj.velocity = vel
        obj.state = self._state
        return obj

    def intersection(self, object_id: int, ego_state: tuple[float, float], ego_zone: tuple[float, float],
                     other_state: tuple[float, float], other_zone: tuple[float, float],
                     other: RssBounds, priority: str, length: float = 0.0) -> Any:
        """One intersection constellation: the ego at ``(p, v)`` on a road for the conflict
        zone ``ego_zone``, the object ``object_id`` at ``(p, v)`` on its own road (zone
        ``other_zone``), ``priority`` one of :data:`PRIORITIES`, vehicles ``length`` m long."""
        c = self.ad.rss.world.Constellation()
        c.constellation_type = self._types[priority]
        ego_road, ego_edges = self.road(0, ego_zone, length)
        obj_road, obj_edges = self.road(3, other_zone, length)
        c.ego_vehicle = self.vehicle(0, True, ego_state[0], ego_state[1], 0, ego_edges, length)
        c.object = self.vehicle(object_id, False, other_state[0], other_state[1], 3, obj_edges, length)
        c.ego_vehicle_road = ego_road
        c.intersecting_road = obj_road
        c.ego_vehicle_rss_dynamics = self.ego_dyn
        c.object_rss_dynamics = self.dynamics(other)
        return c

    def same_direction(self, object_id: int, ego_state: tuple[float, float], ego_length: float,
                       other_state: tuple[float, float], other_length: float, other: RssBounds) -> Any:
        """One same-direction constellation on one lane: the ego's front at ``ego_state[0]``
        (its body ``ego_length`` m behind it) and the object's front at ``other_state[0]``
        (coordinates along the lane; speeds ``[1]``), object ``object_id``. The lane is three
        ``Normal`` segments around both bodies (:meth:`road` without an intersection)."""
        w = self.ad.rss.world
        rear = min(ego_state[0] - ego_length, other_state[0] - other_length)
        front = max(ego_state[0], other_state[0])
        span = max(1.0, float(np.ceil(front - rear + 1.0)))
        key = ("same", span)
        hit = self._roads.get(key)
        if hit is None:
            edges = (-APPROACH, 0.0, span, span + APPROACH)
            area = w.RoadArea()
            for j in range(3):
                area.append(self._lane(j, edges[j + 1] - edges[j], False))
            hit = self._roads[key] = (area, edges)
        area, edges = hit
        shift = rear - 0.5  # the bodies lie inside [0, span]
        c = w.Constellation()
        c.constellation_type = w.ConstellationType.SameDirection
        c.ego_vehicle = self.vehicle(0, True, ego_state[0] - shift, ego_state[1], 0, edges, ego_length)
        c.object = self.vehicle(object_id, False, other_state[0] - shift, other_state[1], 0, edges,
                                other_length)
        c.ego_vehicle_road = area
        c.intersecting_road = w.RoadArea()
        c.ego_vehicle_rss_dynamics = self.ego_dyn
        c.object_rss_dynamics = self.dynamics(other)
        return c

    def world_model(self, time_index: int, constellations: Sequence[Any]) -> Any:
        """The ``WorldModel`` of one time step."""
        wm = self.ad.rss.world.WorldModel()
        wm.time_index = int(time_index)
        wm.default_ego_vehicle_rss_dynamics = self.ego_dyn
        for c in constellations:
            wm.constellations.append(c)
        return wm


def _state(r: Any) -> ConstellationState:
    lon = r.longitudinal_state
    info = lon.rss_state_information
    return ConstellationState(int(r.object_id) - 1, bool(lon.is_safe), str(lon.response), str(info.evaluator),
                              float(info.safe_distance.mDistance), float(info.current_distance.mDistance))


class RssSupervisor:
    """RSS's proper response as a supervisor of a scene (module docstring).

    Parameters
    ----------
    scene : hmhs.scene.Scene
    priorities : str or mapping agent name -> str, optional
        ``"same"`` (default), ``"ego"`` or ``"object"``: one for every agent or per agent name.
    ego_response_time, other_response_time : float, optional
        Response times (s) (default ``scene.dt``); see :func:`scene_dynamics`.
    vehicle_length : float
        Length (m) of every vehicle handed to RSS (default 0: points at the fronts, which is
        all a scene states). With a length ``L`` the intersection area on each path is
        ``[lo, hi − L]`` and a vehicle occupies ``[p − L, p]``: the same distances to enter and
        to leave, but RSS's intersection-centric order compares the vehicles' extents.

    Examples
    --------
    >>> from hmhs.kinematics import LongitudinalDynamics
    >>> from hmhs.scene import Agent, ConflictZone, Mode, Scene
    >>> human = Agent("cross", LongitudinalDynamics(vmin=1.0, vmax=14.0),
    ...               modes=(Mode("a", 0.6), Mode("c", 0.0), Mode("b", -0.6)), d_bar=0.4,
    ...               zones=(ConflictZone(ego=(100.0, 106.4), agent=(50.0, 56.4)),))
    >>> scene = Scene(ego=LongitudinalDynamics(vmin=0.0, vmax=14.0), u_bounds=(-3.0, 1.5),
    ...               agents=(human,), dt=0.1)
    >>> sup = RssSupervisor(scene)
    >>> sup.decide(None, [40.0, 11.0, 0.0, 10.0], 0.5)      # far from the zone: u_d passes
    SupervisorDecision(u=0.5, overridden=False)
    >>> sup.decide(None, [90.0, 11.0, 40.0, 10.0], 0.5).u   # neither can stop any more: brake
    -3.0
    """

    def __init__(self, scene: Any, priorities: str | Mapping[str, str] | None = None, *,
                 ego_response_time: float | None = None, other_response_time: float | None = None,
                 vehicle_length: float = 0.0) -> None:
        self.scene = scene
        self.vehicle_length = float(vehicle_length)
        shortest = min(min(z.ego[1] - z.ego[0], z.agent[1] - z.agent[0]) for _, z in scene.zones)
        if not (math.isfinite(self.vehicle_length) and 0.0 <= self.vehicle_length < shortest):
            raise field_error(ConfigError, "rss.vehicle_length",
                              f"must lie in [0, {shortest!r}) m (the shortest zone interval)", vehicle_length)
        self.ego_bounds, self.agent_bounds = scene_dynamics(
            scene, ego_response_time=ego_response_time, other_response_time=other_response_time)
        names = [a.name for a in scene.agents]
        if priorities is None or isinstance(priorities, str):
            prio = {n: priorities or "same" for n in names}
        else:
            unknown = sorted(set(priorities) - set(names))
            if unknown:
                raise field_error(ConfigError, "rss.priorities", f"must name agents of the scene {names}",
                                  unknown)
            prio = {n: priorities.get(n, "same") for n in names}
        for n, p in prio.items():
            if p not in PRIORITIES:
                raise field_error(ConfigError, f"rss.priorities[{n!r}]", f"must be one of {list(PRIORITIES)}",
                                  p)
        self.priorities = prio
        self.world = RssWorld(self.ego_bounds)
        self._zones = scene.zones
        self.u_bounds = (float(scene.u_bounds[0]), float(scene.u_bounds[1]))
        self.state_dim = int(scene.state_dim)
        self.dt = float(scene.dt)
        self.reset(1)

    def reset(self, batch: int = 1) -> None:
        """Start ``batch`` new episodes (fresh RSS state, time index 0)."""
        ad = self.world.ad
        self._checks = [ad.rss.core.RssCheck() for _ in range(int(batch))]
        self._time = np.zeros(int(batch), dtype=np.int64)

    @property
    def batch(self) -> int:
        return len(self._checks)

    def constellations(self, x: Any) -> tuple[list[Any], list[int]]:
        """The RSS constellations of state ``x`` (2N+2,) and their zone indices."""
        x = np.asarray(x, dtype=float)
        out, zi = [], []
        p0, v0 = float(x[0]), float(x[1])
        for k, (i, z) in enumerate(self._zones):
            p, v = float(x[2 + 2 * i]), float(x[3 + 2 * i])
            if p0 > z.ego[1] or p > z.agent[1]:
                continue  # one of them has left the zone: no collision possible there any more
            a = self.scene.agents[i]
            out.append(self.world.intersection(k + 1, (p0, v0), z.ego, (p, v), z.agent,
                                               self.agent_bounds[i], self.priorities[a.name],
                                               self.vehicle_length))
            zi.append(k)
        return out, zi

    def restriction(self, x: Any, episode: int = 0) -> RssRestriction:
        """RSS's proper response for state ``x`` in episode ``episode`` (advances its time index).

        Raises
        ------
        StateError
            ``x`` is not a finite state of the scene, or RSS rejects the situation.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (self.state_dim,) or not np.all(np.isfinite(x)):
            raise field_error(StateError, "state", f"must be {self.state_dim} finite numbers", x.shape)
        if not 0 <= int(episode) < self.batch:
            raise field_error(StateError, "episode", f"must lie in [0, {self.batch - 1}] (reset(batch))",
                              episode)
        ad = self.world.ad
        self._time[episode] += 1
        cons, zi = self.constellations(x)
        resp = ad.rss.state.ProperResponse()
        states: tuple[ConstellationState, ...] = ()
        if cons:
            wm = self.world.world_model(int(self._time[episode]), cons)
            situation, snapshot = ad.rss.core.RssSituationSnapshot(), ad.rss.state.RssStateSnapshot()
            if not self._checks[episode].calculateProperResponse(wm, situation, snapshot, resp):
                raise field_error(StateError, "rss", "calculateProperResponse rejected the situation",
                                  x.tolist())
            states = tuple(_state(r) for r in snapshot.individual_responses)
            rng = resp.acceleration_restrictions.longitudinal_range
            a_lo, a_hi = float(rng.minimum.mAcceleration), float(rng.maximum.mAcceleration)
            safe = bool(resp.is_safe)
            dangerous = tuple(sorted(int(o) - 1 for o in resp.dangerous_objects))  # object id = zone + 1
        else:
            a_lo, a_hi = self.ego_bounds.brake_max, self.ego_bounds.accel_max
            safe, dangerous = True, ()
        e = self.scene.ego
        v = float(x[1])
        shift = e.k2 * v * v + e.k3
        u_lo, u_hi = self.u_bounds
        lo = min(max((a_lo + shift) / e.k1, u_lo), u_hi)
        hi = min(max((a_hi + shift) / e.k1, u_lo), u_hi)
        return RssRestriction(a_lo, a_hi, lo, hi, safe, len(cons), dangerous, states)

    def decide(self, estimate: Any, state: Any, u_desired: float) -> Any:
        """The input to hold for the next ``dt``: ``u_d`` clipped to RSS's restriction (episode 0;
        ``estimate`` is ignored)."""
        from hmhs.supervisor.order import SupervisorDecision

        r = self.restriction(state, 0)
        ud = float(u_desired)
        u = min(max(ud, r.u_low), r.u_high)
        return SupervisorDecision(u, u != ud)

    def decide_batch(self, estimate_index: Any, states: Any, u_desired: Any) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`decide`, row ``j`` in episode ``j`` (a batch of another size than the
        current one starts new episodes: :meth:`reset`)."""
        x = np.asarray(states, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.state_dim:
            raise field_error(StateError, "states", f"must have shape (n, {self.state_dim})", x.shape)
        n = x.shape[0]
        if n != self.batch:
            self.reset(n)
        ud = np.broadcast_to(np.asarray(u_desired, dtype=float), (n,))
        u = ud.copy()
        clear = np.array([z.ego[1] for _, z in self._zones]).max()
        for j in np.flatnonzero(x[:, 0] <= clear):  # past every zone: nothing to restrict
            r = self.restriction(x[j], int(j))
            u[j] = min(max(ud[j], r.u_low), r.u_high)
        return u, u != ud


def scene_decider(scene: Any) -> RssSupervisor:
    """The campaign's ``rss`` supervisor for ``scene`` (``hmhs.campaign.core.PLUGIN_SUPERVISORS``):
    same priority for every agent, response times ``dt``.

    Examples
    --------
    >>> from hmhs.kinematics import LongitudinalDynamics
    >>> from hmhs.scene import Agent, ConflictZone, Mode, Scene
    >>> human = Agent("cross", LongitudinalDynamics(vmin=1.0, vmax=14.0),
    ...               modes=(Mode("a", 0.6), Mode("c", 0.0), Mode("b", -0.6)), d_bar=0.4,
    ...               zones=(ConflictZone(ego=(100.0, 106.4), agent=(50.0, 56.4)),))
    >>> scene = Scene(ego=LongitudinalDynamics(vmin=0.0, vmax=14.0), u_bounds=(-3.0, 1.5),
    ...               agents=(human,), dt=0.1)
    >>> scene_decider(scene).priorities
    {'cross': 'same'}
    """
    return RssSupervisor(scene)
