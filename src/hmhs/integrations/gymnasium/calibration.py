"""Mode bands of highway-env's drivers, from the environment's own driver-model parameters.

highway-env's other vehicles are ``IDMVehicle`` s. Their longitudinal command each substep is

    a = clip(COMFORT_ACC_MAX (1 - (max(v, 0) / v_target)^DELTA) - COMFORT_ACC_MAX (d*/d)^2,
             -ACC_MAX, ACC_MAX)

with ``v_target`` clipped to ``[0, lane.speed_limit]``; the road's regulation sets ``v_target`` to
0 (yield) or back to the speed limit every ``REGULATION_FREQUENCY``-th of a second, depending on
predicted conflicts; a crashed vehicle brakes with ``a = -v``. Hence, whatever the hidden state
(free driving, following a leader, yielding, and the switches between them, which happen several
times per policy period and so are arbitrary at the supervisor's time scale: Reach of any estimate
is every mode, Lemma 1):

* ``a <= a_hi = min(ACC_MAX, COMFORT_ACC_MAX)`` (the interaction term is <= 0);
* ``a >= a_lo = -ACC_MAX`` (clip); a crashed vehicle brakes with ``a = -v`` and covers at most
  ``v`` more metres: the shield treats it as an obstacle there;
* ``v <= vmax = max(speed limits of its lanes, its speed when first seen)`` (for ``v >= v_target``
  the free term is <= 0, and Euler does not overshoot the target from below because
  ``v + h COMFORT_ACC_MAX (1 - (v/v_t)^DELTA)`` is increasing in ``v`` for the parameters used).

What the model does not cover, and :func:`record` measures on real episodes: speeds below 0 (a
vehicle stopped close behind a leader reverses: the interaction term stays at ``-ACC_MAX``), the
position jump of a collision (``impact``), lateral offsets and heading errors of the footprint
(which size :class:`~hmhs.integrations.gymnasium.geometry.ZoneMargins`), and the ratio of path
progress to speed.

**Vehicles that appear later** (:class:`SpawnModel`): ``IntersectionEnv.step`` calls
``_spawn_vehicle(spawn_probability=config["spawn_probability"])`` after every policy step, which
places an ``IDMVehicle`` on the incoming lane ``("o"+k, "ir"+k, 0)`` of a random corner ``k`` at
lane coordinate ``5 + N(0, 1) * position_deviation`` with speed ``8 + N(0, 1) *
speed_deviation`` (defaults ``position_deviation = speed_deviation = 1``), routed to a random
other corner. The normal draws are unbounded; the model truncates them at ``sigmas`` standard
deviations (default 5: a draw outside has probability ``2 (1 - Phi(5)) = 5.7e-7``, checked by
the shield's monitor, which reports such an arrival as a model violation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmhs.integrations.gymnasium.geometry import Path
from hmhs.integrations.gymnasium.intent import full_routes


@dataclass(frozen=True)
class DriverBand:
    """Acceleration band and top speed of one of the environment's drivers (module docstring)."""

    a_lo: float
    a_hi: float
    vmax: float


def driver_band(vehicle: object, path: Path) -> DriverBand:
    """The band of an ``IDMVehicle`` on ``path``, from its own class parameters (module docstring)."""
    acc_max = float(vehicle.ACC_MAX)
    comfort = float(vehicle.COMFORT_ACC_MAX)
    limits = [
        float(lane.speed_limit) for lane in path.lanes if getattr(lane, "speed_limit", None) is not None
    ]
    vmax = max(limits + [float(vehicle.speed)]) if limits else max(float(vehicle.speed), 40.0)
    return DriverBand(a_lo=-acc_max, a_hi=min(acc_max, comfort), vmax=vmax)


# the constants of IntersectionEnv._spawn_vehicle (highway-env 1.10-1.12): lane coordinate
# longitudinal + 5.0 + N * position_deviation, speed 8.0 + N * speed_deviation (checked against
# sampled spawns in tests/test_gymnasium_shield.py)
SPAWN_OFFSET = 5.0
SPAWN_SPEED = 8.0


@dataclass(frozen=True)
class SpawnModel:
    """Where, how fast and along which routes the environment may add a vehicle after a step.

    Parameters
    ----------
    routes : tuple of tuple
        Every route a new vehicle can get, ``((from, to, id), ...)`` from its spawn lane on.
    s_max : float
        Largest lane coordinate of a new vehicle on its spawn lane [m].
    v_max : float
        Largest speed of a new vehicle [m/s].
    band : DriverBand
        Its acceleration band; ``vmax = max(speed limits, v_max)`` (module docstring).
    dims : (float, float)
        Its length and width [m].
    sigmas : float
        Truncation of the normal draws (module docstring).
    """

    routes: tuple
    s_max: float
    v_max: float
    band: DriverBand
    dims: tuple
    sigmas: float

    def contains(self, lane_index: tuple, lane_s: float, speed: float) -> bool:
        """Whether a vehicle that just appeared at ``lane_s`` on ``lane_index`` with ``speed`` fits."""
        lanes = {r[0][:2] for r in self.routes}
        return tuple(lane_index[:2]) in lanes and lane_s <= self.s_max + 1e-9 and speed <= self.v_max + 1e-9


def spawn_model(env: object, sigmas: float = 5.0) -> SpawnModel | None:
    """The :class:`SpawnModel` of a highway-env ``IntersectionEnv`` (``None`` if it adds no vehicles).

    Read from the environment: its network (the four incoming lanes ``o k -> ir k`` and the
    routes ``plan_route_to`` gives), ``config["spawn_probability"]``, the default deviations of
    ``_spawn_vehicle`` and the class parameters of ``config["other_vehicles_type"]``.
    """
    import inspect

    from highway_env import utils

    u = env.unwrapped
    spawn = getattr(u, "_spawn_vehicle", None)
    if spawn is None or float(u.config.get("spawn_probability", 0.0)) <= 0.0:
        return None
    params = inspect.signature(spawn).parameters
    dev_s = float(params["position_deviation"].default)
    dev_v = float(params["speed_deviation"].default)
    net = u.road.network
    routes = full_routes(net)  # spawned vehicles take any entry-to-exit route
    cls = utils.class_from_path(u.config["other_vehicles_type"])
    v_max = SPAWN_SPEED + sigmas * dev_v
    limits = [float(net.get_lane(r).speed_limit) for route in routes for r in route]
    band = DriverBand(
        a_lo=-float(cls.ACC_MAX),
        a_hi=min(float(cls.ACC_MAX), float(cls.COMFORT_ACC_MAX)),
        vmax=max(limits + [v_max]),
    )
    return SpawnModel(
        routes=tuple(routes),
        s_max=SPAWN_OFFSET + sigmas * dev_s,
        v_max=v_max,
        band=band,
        dims=(float(cls.LENGTH), float(cls.WIDTH)),
        sigmas=float(sigmas),
    )


def canonical_route(vehicle: object) -> list:
    """The vehicle's remaining route, starting with its current lane."""
    route = list(getattr(vehicle, "route", None) or [vehicle.lane_index])
    lane = vehicle.lane_index
    if route[0][:2] != lane[:2]:
        route = [lane] + [r for r in route if r[:2] != lane[:2]]
    return route


@dataclass
class Record:
    """Per-substep samples of every vehicle (arrays of equal length)."""

    episode: np.ndarray
    vehicle: np.ndarray
    ego: np.ndarray
    curved: np.ndarray
    s: np.ndarray
    lat: np.ndarray
    heading_error: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    progress_ratio: np.ndarray
    crashed: np.ndarray
    lane_from: np.ndarray
    lane_lon: np.ndarray
    region: np.ndarray
    distance: np.ndarray
    ext_inner: np.ndarray
    ext_outer: np.ndarray


def _curve_relation(path: Path, vehicle: object, s: float) -> tuple[str, float, float, float]:
    """Region ("inside", "after", "before", "far") and distance to the nearest curve, and the body's
    excess extent on that curve's inner and outer side (:func:`.geometry.footprint_extent`)."""
    from hmhs.integrations.gymnasium.geometry import footprint_extent

    lat_left, heading = path.offset_left(vehicle.position, s)
    herr = (vehicle.heading - heading + np.pi) % (2 * np.pi) - np.pi
    left, right, _ = footprint_extent(lat_left, herr, float(vehicle.LENGTH), float(vehicle.WIDTH))
    best = ("far", np.inf, float(max(left, right)), float(max(left, right)))
    for start, end, turn in path.curves:
        if start <= s <= end:
            cand = ("inside", s - start)
        elif s > end:
            cand = ("after", s - end)
        else:
            cand = ("before", start - s)
        if cand[0] == "inside" or cand[1] < best[1]:
            inner, outer = (left, right) if turn > 0 else (right, left)
            best = (cand[0], float(cand[1]), float(inner), float(outer))
            if cand[0] == "inside":
                break
    return best


def record(env: object, episodes: int, seed: int, policy=None) -> Record:
    """Run ``episodes`` episodes and sample every vehicle at every simulation substep.

    The road's ``step`` is wrapped on the instance for the duration of an episode (the environment
    is otherwise untouched). Path coordinates are taken on each vehicle's route fixed when first
    seen, exactly as the shield does.
    """
    from highway_env.road.lane import CircularLane

    u = env.unwrapped
    rng = np.random.default_rng(seed)
    rows: list[tuple] = []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        road = u.road
        paths: dict[int, tuple[object, Path, list]] = {}
        orig = road.step

        def step(dt, road=road, orig=orig, ep=ep, paths=paths):
            before = {}
            for v in road.vehicles:
                if id(v) not in paths or paths[id(v)][0] is not v:
                    p = Path.from_route(road.network, canonical_route(v))
                    paths[id(v)] = (v, p, [0])
                before[id(v)] = (v.speed, paths[id(v)][1].locate(v.position, paths[id(v)][2][0])[0])
            orig(dt)
            for v in road.vehicles:
                if id(v) not in before:
                    continue
                _, p, hint = paths[id(v)]
                s, lat, j = p.locate(v.position, hint[0])
                hint[0] = j
                lane = p.lanes[j]
                lon = s - p._starts[j]
                herr = (v.heading - lane.heading_at(lon) + np.pi) % (2 * np.pi) - np.pi
                v0, s_prev = before[id(v)]
                ratio = (s - s_prev) / (v0 * dt) if v0 > 0.5 else np.nan
                region, dist, inner, outer = _curve_relation(p, v, s)
                rows.append(
                    (
                        ep,
                        id(v),
                        v in u.controlled_vehicles,
                        isinstance(lane, CircularLane),
                        s,
                        lat,
                        herr,
                        v.speed,
                        (v.speed - v0) / dt,
                        ratio,
                        v.crashed,
                        p.lane_ids[j][0],
                        lon,
                        region,
                        dist,
                        inner,
                        outer,
                    )
                )

        road.step = step
        done = False
        while not done:
            action = policy(rng) if policy is not None else u.action_space.sample()
            _, _, term, trunc, _ = env.step(action)
            done = term or trunc
        road.step = orig
    cols = list(zip(*rows, strict=True)) if rows else [()] * 17
    return Record(*(np.asarray(c) for c in cols))


def summarize(rec: Record) -> dict[str, float]:
    """Extremes of a :class:`Record` for the drivers that are not crashed (the margins' evidence)."""
    out: dict[str, float] = {}
    for who, m_who in (("agent", ~rec.ego.astype(bool)), ("ego", rec.ego.astype(bool))):
        ok = m_who & ~rec.crashed.astype(bool)
        for kind, m_kind in (("straight", ~rec.curved.astype(bool)), ("curve", rec.curved.astype(bool))):
            m = ok & m_kind
            if not m.any():
                continue
            out[f"{who}.{kind}.max_abs_lat"] = float(np.abs(rec.lat[m]).max())
            out[f"{who}.{kind}.max_abs_heading_error_deg"] = float(
                np.degrees(np.abs(rec.heading_error[m]).max())
            )
            r = rec.progress_ratio[m]
            r = r[np.isfinite(r)]
            if r.size:
                out[f"{who}.{kind}.progress_ratio_min"] = float(r.min())
                out[f"{who}.{kind}.progress_ratio_max"] = float(r.max())
        out[f"{who}.speed_min"] = float(rec.speed[ok].min())
        out[f"{who}.speed_max"] = float(rec.speed[ok].max())
        out[f"{who}.accel_min"] = float(rec.accel[ok].min())
        out[f"{who}.accel_max"] = float(rec.accel[ok].max())
    # largest backward move of an agent after it was at its furthest point (reversing)
    back = 0.0
    agent = ~rec.ego.astype(bool) & ~rec.crashed.astype(bool)
    for key in np.unique(np.stack([rec.episode[agent], rec.vehicle[agent]], 1), axis=0):
        m = agent & (rec.episode == key[0]) & (rec.vehicle == key[1])
        s = rec.s[m]
        back = max(back, float(np.max(np.maximum.accumulate(s) - s)))
    out["agent.max_reverse_m"] = back
    return out


def check_route_estimator(
    env: object, episodes: int, seed: int, margin: float = 1.0, margins: object = None, policy=None
) -> dict[str, float]:
    """Def. 10 check of :class:`.intent.RouteEstimator` against the environment's ground truth.

    Runs ``episodes`` episodes (random actions drawn from ``numpy.random.default_rng(seed)``
    unless ``policy(rng)`` is given; environment seeds ``seed, seed + 1, ...``; no shield, so each
    step costs only the environment's own step) and, after every policy step, updates one
    estimator per vehicle from its observed position and heading only, then compares the
    estimate with the vehicle's true exit (the last node of its ``route``, read here as ground
    truth). Also measures each driver's acceleration per simulation substep against the band
    of all modes ``[-ACC_MAX, min(ACC_MAX, COMFORT_ACC_MAX)]`` and by regulation mode
    (``target_speed == 0``: yielding).

    Returns
    -------
    dict
        ``steps`` (policy steps), ``observations`` (vehicle-steps), ``excluded`` (observations
        whose estimate lacked the true route: Def. 10 requires 0), ``inconsistent``
        (observations consistent with no route of the estimate), ``resolved`` (share of
        observations with one route left), ``substeps``, ``accel_min``, ``accel_max``,
        ``outside_band`` (non-crashed substep samples outside the band), ``yield_accel_max``
        (largest acceleration of a yielding driver above 0.5 m/s) and the first exclusions.

    Examples
    --------
    >>> import gymnasium as gym, highway_env
    >>> out = check_route_estimator(gym.make("intersection-v2"), 1, seed=0)
    >>> out["excluded"]
    0
    """
    from highway_env import utils

    from hmhs.integrations.gymnasium.geometry import ZoneMargins
    from hmhs.integrations.gymnasium.intent import RouteEstimator, route_key

    margins = margins or ZoneMargins()
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    out = {"steps": 0, "observations": 0, "excluded": 0, "inconsistent": 0, "resolved": 0,
           "substeps": 0, "accel_min": np.inf, "accel_max": -np.inf, "outside_band": 0,
           "yield_accel_max": -np.inf, "yield_samples": 0, "examples": []}
    for ep in range(episodes):
        env.reset(seed=int(seed) + ep)
        road = u.road
        cls = utils.class_from_path(u.config["other_vehicles_type"])
        lo, hi = -float(cls.ACC_MAX), min(float(cls.ACC_MAX), float(cls.COMFORT_ACC_MAX))
        routes = full_routes(road.network)
        paths = tuple(Path.from_route(road.network, list(r)) for r in routes)
        keys = [route_key(r) for r in routes]
        est: dict[int, tuple[object, RouteEstimator]] = {}
        orig = road.step

        def step(dt, road=road, orig=orig, lo=lo, hi=hi):
            before = [(v, float(v.speed), getattr(v, "target_speed", None) == 0) for v in road.vehicles
                      if v not in u.controlled_vehicles]
            orig(dt)
            for v, v0, yielding in before:
                if v.crashed or v not in road.vehicles:
                    continue
                a = (float(v.speed) - v0) / dt
                out["substeps"] += 1
                out["accel_min"] = min(out["accel_min"], a)
                out["accel_max"] = max(out["accel_max"], a)
                out["outside_band"] += int(a < lo - 1e-9 or a > hi + 1e-9)
                if yielding and v0 > 0.5:
                    out["yield_samples"] += 1
                    out["yield_accel_max"] = max(out["yield_accel_max"], a)

        road.step = step
        done = False
        while not done:
            if policy is not None:
                action = policy(rng)
            elif hasattr(u.action_space, "n"):
                action = int(rng.integers(u.action_space.n))
            else:
                action = rng.uniform(-1, 1, size=u.action_space.shape).astype(np.float32)
            _, _, term, trunc, _ = env.step(action)
            done = term or trunc
            out["steps"] += 1
            for v in road.vehicles:
                if v in u.controlled_vehicles or not getattr(v, "route", None):
                    continue
                item = est.get(id(v))
                if item is None or item[0] is not v:
                    item = (v, RouteEstimator(routes, paths, margins, margin,
                                              dims=(float(v.LENGTH), float(v.WIDTH))))
                    est[id(v)] = item
                e = item[1]
                before_bad = e.inconsistent
                got = e.update(v.position, float(v.heading), speed=float(v.speed), crashed=bool(v.crashed))
                out["observations"] += 1
                out["inconsistent"] += int(e.inconsistent > before_bad)
                out["resolved"] += int(len(got) == 1)
                exit_node = v.route[-1][1]
                if not any(keys[i][1] == exit_node for i in got):
                    out["excluded"] += 1
                    if len(out["examples"]) < 5:
                        out["examples"].append({"episode": ep, "lane": v.lane_index, "exit": exit_node,
                                                "estimate": sorted(keys[i] for i in got)})
        road.step = orig
    out["resolved"] = out["resolved"] / max(out["observations"], 1)
    return out
