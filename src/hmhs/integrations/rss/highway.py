"""RSS as a shield of a highway-env intersection: :class:`RssShield`, beside hmhs's
:class:`hmhs.integrations.gymnasium.SafetyShield`.

The RSS shield observes the road exactly as hmhs's default shield does (it *is* that shield's
observation: :meth:`SafetyShield._road_vehicles` is the one place vehicles are read, and only
position, speed, heading, size and whether crashed; lanes are map-matched; each vehicle's
possible paths are the routes consistent with its observations so far, from the same route
tracking). Only the decision differs: instead of hmhs's plans against occupancy windows, the
action is checked against RSS's proper response, computed by ``ad_rss`` (``RssCheck::
calculateProperResponse``, through :class:`.supervisor.RssWorld`). The comparison on the same
episodes therefore measures the decision rule, not the sensing.

Constellations (one RSS object id per vehicle, path and zone, stable over the episode)
---------------------------------------------------------------------------------------
- **Intersection**: for every vehicle whose path meets the ego's (the shield's *modelled*
  vehicles: followers behind the ego on its lane are excluded, as RSS's rear vehicle is the
  responsible one), for every path still possible for it, every conflict zone of the two paths
  (:func:`hmhs.integrations.gymnasium.geometry.conflict_boxes`: the centre coordinates on each
  path at which the footprints can overlap) that is not a shared stretch (same lane on both
  paths) is one intersection constellation; touching boxes of one crossing or merge are joined
  into their hull ``[elo, ehi] x [alo, ahi]``. Each vehicle is a point at its centre on a
  one-lane road ``Normal | Intersection [lo, hi] | Normal`` (the geometry of
  :mod:`.supervisor`), so RSS's distances to enter and to leave the intersection are exactly
  ``lo - s`` and ``hi - s``. A zone that either vehicle has passed (``s > hi``) gives none.
- **Priority** from the map: the ``priority`` of the lane at the middle of the zone on each
  path; the higher one has the right of way (``IntersectionEgoHasPriority`` /
  ``IntersectionObjectHasPriority``). Equal priorities follow highway-env's rule
  (``RegulatedRoad.respect_priorities``): the vehicle behind yields, i.e. the ego has to yield
  when ``direction_ego . (p_other - p_ego) > direction_other . (p_ego - p_other)``.
- **Same direction**: a vehicle on a lane of the ego's path (map-matched) and ahead of it is
  also one ``SameDirection`` constellation along the ego's path, bodies of their own
  ``LENGTH`` (the ego's front ``s_ego + L_ego / 2``, the other's ``s + L / 2`` projected on the
  ego's path).

Parameters: the bounds hmhs's shield uses
-----------------------------------------
- ``response_time``: ego and others the policy period ``T`` (the action is held for one period;
  the others are observed once per period);
- ego ``accel_max``: ``KP_A * max(target_speeds)`` (the largest acceleration highway-env's
  speed controller ``a = KP_A (v_target - v)`` produces at any speed >= 0); ``brake_max``:
  ``-KP_A * v_max`` (target 0 at the top speed); ``brake_min``: the constant deceleration with
  the same stopping distance from the top target speed as the ego's strongest braking (SLOWER
  every period, :class:`hmhs.integrations.gymnasium.plans.MetaActionEgo`, exact in the sampled
  time, plus its tail bound); ``max_speed_on_acceleration``: ``v_max`` = the larger of the top
  target speed and the speed at reset;
- others: the band of the environment's driver class that hmhs's shield assumes
  (:meth:`SafetyShield._driver_class_band`: ``[-ACC_MAX, min(ACC_MAX, COMFORT_ACC_MAX)]`` =
  ``[-6, 3]`` m/s², top speed the largest speed limit): ``accel_max`` = top of the band,
  ``brake_max`` = ``brake_min`` = ``brake_min_correct`` = bottom of the band (a yielding driver
  brakes at exactly ``-ACC_MAX``: measured by the shield's Def. 10 check), ``max_speed`` = its
  top speed;
- lateral accelerations 0 (lane keeping; lateral safety is not what a longitudinal shield
  decides), fluctuation margin and minimal longitudinal distance 0.

RSS's constant ``brake_min`` is exact for the ego only at the top speed: highway-env's speed
controller brakes proportionally to the speed, so at lower speeds the ego needs longer than
``v^2 / (2 |brake_min|)`` to stop (no constant would be valid at every speed: the controller's
stopping distance ``~ tau v`` exceeds ``v^2 / (2 b)`` for every ``b > 0`` as ``v -> 0``).

The decision: RSS returns a longitudinal acceleration range ``[a_lo, a_hi]`` (the ego's full
range when every constellation is safe, ``[brake_max, brake_min]`` under a braking response).
Every discrete meta-action (SLOWER, IDLE, FASTER) is ranked by the acceleration it commands
at the decision (highway-env's speed controller ``KP_A (v_target - v)`` with the action's new
target; RSS restricts the current acceleration; the controller's acceleration then decays
within the period, which the ego's ``brake_min`` above accounts for): the desired
action is applied when its acceleration lies in the range, else the action in the range
nearest to it, else (no action in the range: recorded as not admissible) the strongest
braking. Continuous actions (``intersection-v1``) are refused (:class:`ConfigError`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmhs.errors import ConfigError, StateError, field_error
from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings
from hmhs.integrations.gymnasium.plans import MetaActionEgo
from hmhs.integrations.rss.supervisor import RssBounds, RssWorld, ad_rss

__all__ = ["RssShield", "ego_bounds", "join_zones", "zone_priority"]


def ego_bounds(model: MetaActionEgo, v_max: float) -> RssBounds:
    """RSS dynamics of highway-env's controlled vehicle under discrete meta-actions
    (module docstring).

    Examples
    --------
    >>> m = MetaActionEgo((0.0, 4.5, 9.0), 0.6, 1 / 15, 15)
    >>> b = ego_bounds(m, 10.0)
    >>> (b.response_time, b.accel_max, round(b.brake_max, 3), b.max_speed)
    (1.0, 15.0, -16.667, 10.0)
    >>> -15.0 < b.brake_min < 0.0
    True
    """
    kp = 1.0 / model.tau
    top = float(max(model.target_speeds))
    periods = 40  # SLOWER every period from the top target speed: the lowest target is reached
    sp = model.speeds(top, top, ("SLOWER",), "SLOWER", periods)[0]
    distance = model.h * float(np.sum(sp)) + float(model.tail(sp[-1:])[0])
    b_min = -top * top / (2.0 * distance)
    v_max = max(float(v_max), top)
    return RssBounds(model.period, kp * top, b_min, min(-kp * v_max, b_min), b_min, v_max, 0.0, b_min)


def join_zones(boxes: np.ndarray) -> list[tuple[float, float, float, float]]:
    """The crossing and merge zones of conflict boxes ``(elo, ehi, alo, ahi, shared)``: shared
    boxes dropped, boxes that touch in both coordinates joined into their hull.

    Examples
    --------
    >>> join_zones(np.array([[0, 2, 5, 7, 0], [2, 4, 6, 9, 0], [10, 12, 0, 1, 0], [20, 22, 20, 22, 1]]))
    [(0.0, 4.0, 5.0, 9.0), (10.0, 12.0, 0.0, 1.0)]
    """
    b = np.asarray(boxes, dtype=float).reshape(-1, 5)
    b = b[b[:, 4] < 0.5]
    out: list[list[float]] = []
    for row in b[np.argsort(b[:, 0], kind="stable")]:
        for z in out:
            touch = row[0] <= z[1] + 1e-9 and row[1] >= z[0] - 1e-9
            if touch and row[2] <= z[3] + 1e-9 and row[3] >= z[2] - 1e-9:
                z[0], z[1] = min(z[0], row[0]), max(z[1], row[1])
                z[2], z[3] = min(z[2], row[2]), max(z[3], row[3])
                break
        else:
            out.append([float(x) for x in row[:4]])
    return [tuple(float(x) for x in z) for z in out]


def zone_priority(ego_lane_priority: int, other_lane_priority: int, ego_pose: tuple,
                  other_pose: tuple) -> str:
    """RSS priority (``"ego"``, ``"object"``) of one intersection constellation from the lanes'
    ``priority`` and, for equal priorities, highway-env's "the vehicle behind yields" with the
    observed positions and headings ``((x, y), heading)``.

    Examples
    --------
    >>> zone_priority(3, 1, ((0, 0), 0.0), ((10, 0), 0.0))
    'ego'
    >>> zone_priority(1, 1, ((0, 0), 0.0), ((10, 5), np.pi / 2))   # the ego is behind
    'object'
    """
    if ego_lane_priority != other_lane_priority:
        return "ego" if ego_lane_priority > other_lane_priority else "object"
    pe, he = np.asarray(ego_pose[0], dtype=float), float(ego_pose[1])
    po, ho = np.asarray(other_pose[0], dtype=float), float(other_pose[1])
    ahead_of_ego = float(np.dot([np.cos(he), np.sin(he)], po - pe))
    ahead_of_other = float(np.dot([np.cos(ho), np.sin(ho)], pe - po))
    return "object" if ahead_of_ego > ahead_of_other else "ego"


class RssShield(SafetyShield):
    """RSS's proper response as a shield of a highway-env intersection (module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        As for :class:`SafetyShield`, with the ``DiscreteMetaAction`` longitudinal action.
    settings : ShieldSettings, optional
        Observation and route tracking (default: observation only, routes estimated from the
        lane geometry); ``intent="oracle"`` would read routes from the simulator.
    enforce : bool
        Apply the decision (``False``: observe only).

    Examples
    --------
    >>> import gymnasium as gym, highway_env
    >>> env = RssShield(gym.make("intersection-v2"))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(2)  # FASTER
    >>> sorted(info["shield"]["rss"])
    ['accel_range', 'constellations', 'dangerous', 'safe']
    """

    def __init__(self, env: Any, settings: ShieldSettings | None = None, *, enforce: bool = True) -> None:
        super().__init__(env, settings, enforce=enforce)
        self._ad = ad_rss()
        self._world: RssWorld | None = None
        self.last_rss: dict[str, Any] = {}
        #: RSS's state of every constellation at the last decision: object id -> (is_safe,
        #: evaluator, longitudinal response); see :meth:`object_ids` for a vehicle's ids
        self.last_states: dict[int, tuple[bool, str, str]] = {}

    def ego_action_model(self) -> MetaActionEgo:
        m = super().ego_action_model()
        if not isinstance(m, MetaActionEgo):
            raise field_error(ConfigError, "env.action.type",
                              "must be DiscreteMetaAction for the rss shield", type(m).__name__)
        return m

    def reset(self, **kwargs):
        obs, info = super().reset(**kwargs)
        u = self.env.unwrapped
        bounds = ego_bounds(self.ego_model, float(u.vehicle.speed))
        if self._world is None or self._world.ego_bounds != bounds:
            self._world = RssWorld(bounds)
        self._check = self._ad.rss.core.RssCheck()
        self._time = 0
        self._next_id = 1
        self._zones: dict[tuple, list] = {}
        self.last_rss = {}
        self.last_states = {}
        info["shield"]["rss"] = {}
        return obs, info

    def _object_id(self, ag, sub: tuple) -> int:
        # ids belong to the tracked vehicle (not to id(vehicle), which Python reuses for a
        # vehicle added later): RSS keeps per-object state across time steps
        ids = ag.__dict__.setdefault("rss_ids", {})
        if sub not in ids:
            ids[sub] = self._next_id
            self._next_id += 1
        return ids[sub]

    def object_ids(self, vehicle: Any) -> list[int]:
        """The RSS object ids of ``vehicle``'s constellations so far (empty if never handed over)."""
        ag = self.tracked(vehicle)
        if ag is None:
            return []
        return sorted(ag.__dict__.get("rss_ids", {}).values())

    def _joined(self, h) -> list:
        k = (h.path.lane_ids, id(h.boxes))
        z = self._zones.get(k)
        if z is None:
            z = self._zones[k] = (h.boxes, join_zones(h.boxes))  # keep the array alive: id stays unique
        return z[1]

    def constellations(self) -> list:
        """The RSS constellations of the current observation (module docstring)."""
        u = self.env.unwrapped
        ego = u.vehicle
        world = self._world
        # RSS's speeds are >= 0: a vehicle rolling back (stopped IDM vehicles do, by centimetres
        # per second) is handed over as standing
        path, s0, hint = self.ego_progress
        v0 = max(0.0, float(ego.speed))
        ego_lanes = {lid[:2]: j for j, lid in enumerate(path.lane_ids)}
        le = float(ego.LENGTH)
        ego_pose = (ego.position, float(ego.heading))
        out = []
        for ag in self.tracked_agents():
            if not ag.modelled:
                continue
            v = ag.vehicle
            speed = max(0.0, ag.v)
            bounds = self._agent_bounds(ag.band)
            pose = (v.position, float(v.heading))
            j = ego_lanes.get(self.lane_index(v)[:2])
            if j is not None and j >= hint:
                s, _, _ = path.locate(v.position, hint)
                if s > s0:
                    lo = float(v.LENGTH)
                    out.append(world.same_direction(self._object_id(ag, ("same",)), (s0 + le / 2, v0), le,
                                                    (s + lo / 2, speed), lo, bounds))
            for i in ag.active:
                h = ag.hyps[i]
                for z, (elo, ehi, alo, ahi) in enumerate(self._joined(h)):
                    if s0 > ehi or h.s > ahi or ehi <= elo or ahi <= alo:
                        continue
                    pe = path.lanes[int(path.lane_of((elo + ehi) / 2))].priority
                    pa = h.path.lanes[int(h.path.lane_of((alo + ahi) / 2))].priority
                    prio = zone_priority(int(pe), int(pa), ego_pose, pose)
                    out.append(world.intersection(self._object_id(ag, (i, z)), (s0, v0), (elo, ehi),
                                                  (h.s, speed), (alo, ahi), bounds, prio))
        return out

    def _agent_bounds(self, band) -> RssBounds:
        lo = float(band.a_lo)
        return RssBounds(self.period, max(0.0, float(band.a_hi)), lo, lo, lo, float(band.vmax), 0.0, lo)

    def restriction(self) -> dict[str, Any]:
        """RSS's proper response now: ``safe``, ``accel_range`` (m/s²), ``constellations``,
        ``dangerous`` (object ids); advances RSS's time index (call once per decision)."""
        self._time += 1
        cons = self.constellations()
        eb = self._world.ego_bounds
        self.last_states = {}
        if not cons:
            return {"safe": True, "accel_range": (eb.brake_max, eb.accel_max), "constellations": 0,
                    "dangerous": ()}
        ad = self._ad
        wm = self._world.world_model(self._time, cons)
        situation, snapshot = ad.rss.core.RssSituationSnapshot(), ad.rss.state.RssStateSnapshot()
        resp = ad.rss.state.ProperResponse()
        if not self._check.calculateProperResponse(wm, situation, snapshot, resp):
            raise field_error(StateError, "rss", "calculateProperResponse rejected the situation", self._time)
        for r in snapshot.individual_responses:
            lon = r.longitudinal_state
            self.last_states[int(r.object_id)] = (bool(lon.is_safe), str(lon.rss_state_information.evaluator),
                                                  str(lon.response))
        rng = resp.acceleration_restrictions.longitudinal_range
        return {"safe": bool(resp.is_safe),
                "accel_range": (float(rng.minimum.mAcceleration), float(rng.maximum.mAcceleration)),
                "constellations": len(cons),
                "dangerous": tuple(sorted(int(o) for o in resp.dangerous_objects))}

    def decide(self, action):
        """The action to apply for ``action`` now and the decision record (no env step): the
        desired action if its acceleration lies in RSS's range, else the nearest one inside,
        else the strongest braking."""
        r = self.restriction()
        cands, mean_accs, want = self.candidates(action)
        accs = self.commanded_accelerations(mean_accs)
        a_lo, a_hi = r["accel_range"]
        ok = (accs >= a_lo - 1e-9) & (accs <= a_hi + 1e-9)
        if ok[want]:
            pick, admissible = want, True
        elif ok.any():
            idx = np.nonzero(ok)[0]
            pick, admissible = int(idx[np.argmin(np.abs(accs[idx] - accs[want]))]), True
        else:
            pick, admissible = int(np.argmin(accs)), False
        ego = self.env.unwrapped.vehicle
        m = self.ego_model
        v0 = float(ego.speed)
        first = m.speeds(v0, float(ego.target_speed), (m.actions[pick],), "IDLE", 1)[0]
        self.record_applied(v0, first)  # the applied period, for the monitor
        self.last_accelerations = (float(accs[want]), float(accs[pick]))
        self.last_rss = r
        return cands[pick], pick != want, admissible, np.inf

    def decision_record(self, action, applied, overridden, admissible, margin, violations) -> dict:
        out = super().decision_record(action, applied, overridden, admissible, margin, violations)
        out["rss"] = dict(self.last_rss)
        return out
