"""One SUMO episode of the four-way scene, driven through libsumo.

The automated vehicle ("ego") is inserted with speed mode 0 (every SUMO safety check off for
it: safe speed, maximum acceleration/deceleration, right of way) and its acceleration is set
every step with ``vehicle.setAcceleration(ego, u, dt)``. With ``--step-method.ballistic`` SUMO
then moves it exactly as hmhs' model does over a step with input held (``p' = p + v dt +
u dt²/2``, ``v' = v + u dt``; checked in the tests to 1e-12 m), so the supervisor's sampled-time
guarantee applies to the vehicle SUMO moves. The foes are SUMO's own drivers (Krauss, the vTypes
of ``data/fourway.rou.xml``), one per foe route, each of a randomly drawn, hidden type.

Measurements: after each step, each vehicle's path position (front bumper, ``network``) and
speed as SUMO reports them; a measurement-error model (``measure``) may be applied on top.
Collisions: SUMO's own junction collision check (``--collision.check-junctions``,
``--collision.action warn``, ``--collision.mingap-factor 0``: physical overlap only); the episode
records the first collision involving the ego and stops.

libsumo runs one simulation per process: :class:`SumoSession` starts it once and reloads the
network per episode (``simulation.load``, about 13 ms).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hmhs.errors import ConfigError, field_error
from hmhs.integrations.sumo.network import NET_FILE, ROUTE_FILE, RoutePath, load_paths

__all__ = [
    "EGO_ROUTE",
    "FOE_ROUTES",
    "EpisodeRecord",
    "EpisodeSpec",
    "NominalDriver",
    "SumoSession",
    "sample_episode",
    "sumo_args",
]

EGO_ROUTE = "ego"
#: Foe routes in agent order (agent 1, 2, 3 of the scene).
FOE_ROUTES: tuple[str, ...] = ("cross_we", "cross_ew", "left_ns")


def sumo_args(dt: float, seed: int, net: str | Any = NET_FILE, routes: str | Any = ROUTE_FILE) -> list[str]:
    """The SUMO command line of an episode (headless ``sumo``; libsumo ignores the binary name)."""
    return [
        "sumo", "-n", str(net), "-r", str(routes),
        "--step-length", repr(float(dt)),
        "--step-method.ballistic", "true",
        "--collision.check-junctions", "true",
        "--collision.action", "warn",
        "--collision.mingap-factor", "0",
        "--seed", str(int(seed)),
        "--no-step-log", "true", "--no-warnings", "true",
        "--time-to-teleport", "-1",
        "--insertion-checks", "none",  # insert at the sampled position and speed, as drawn
    ]


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of random traffic (all positions are path positions, m; speeds m/s).

    ``foe_types[i]``, ``foe_pos[i]``, ``foe_speed[i]`` belong to ``FOE_ROUTES[i]``; ``seed`` is
    SUMO's own random seed (dawdling, ``jmIgnoreFoeProb`` draws).
    """

    seed: int
    ego_pos: float
    ego_speed: float
    foe_types: tuple[str, ...]
    foe_pos: tuple[float, ...]
    foe_speed: tuple[float, ...]
    duration: float = 30.0


def sample_episode(
    rng: np.random.Generator, speed_factors: dict[str, float], duration: float = 30.0,
    spawn: dict[str, Any] | None = None,
) -> EpisodeSpec:
    """Random traffic: the ego 60-110 m before the junction at 8-13 m/s; each foe of a uniformly
    drawn type (``speed_factors``: type id -> its ``speedFactor``), 40-140 m before the junction
    at 0.6-1.0 of its desired speed (lane speed x speedFactor), so that arrivals at the junction
    overlap with the ego's in most episodes.

    ``spawn`` (``scenario.spawn_of``; default the shipped junction's): ``ego_entry`` and
    ``foe_entry`` (path positions the distances are counted back from), ``foe_lane_speed``, and
    on a user's network ``ego_range`` / ``foe_range`` (the distance ranges, shortened where a
    route has less room) and ``ego_speed_cap`` (the lowest lane speed of the ego's approach)."""
    foe_types = sorted(speed_factors)
    sp = _FOURWAY_SPAWN if spawn is None else spawn
    stop = sp["ego_entry"]
    entry = np.asarray(sp["foe_entry"], dtype=float)
    n = entry.size
    types = tuple(str(foe_types[i]) for i in rng.integers(0, len(foe_types), n))
    lane_speed = np.array(sp["foe_lane_speed"])
    lo, hi = sp.get("ego_range", (60.0, 110.0))
    seed = int(rng.integers(1, 2**31 - 1))
    ego_pos = float(stop - rng.uniform(lo, hi))
    ego_speed = float(rng.uniform(8.0, 13.0))
    if "ego_speed_cap" in sp:
        ego_speed = min(ego_speed, float(sp["ego_speed_cap"]))
    if "foe_range" in sp:
        rng_lo, rng_hi = (np.array([r[i] for r in sp["foe_range"]]) for i in (0, 1))
        foe_pos = entry - rng.uniform(rng_lo, rng_hi)
    else:
        foe_pos = stop - rng.uniform(40.0, 140.0, n)
    return EpisodeSpec(
        seed=seed,
        ego_pos=ego_pos,
        ego_speed=ego_speed,
        foe_types=types,
        foe_pos=tuple(float(x) for x in foe_pos),
        foe_speed=tuple(
            float(x) for x in lane_speed * [speed_factors[t] for t in types] * rng.uniform(0.6, 1.0, n)
        ),
        duration=float(duration),
    )


#: A foe distance of ``vehicle.getJunctionFoes`` this large is not read as a distance: SUMO 1.28
#: reports about 10000 + d for some merging foes that approach through another junction (seen
#: on the Aachen network); those conflicts are checked on the ego's side only and counted
#: (``foe_distance_unknown``).
_NO_DISTANCE = 1000.0

#: Spawn constants of the shipped junction: its entry (192.8 m on every route, network tests)
#: and the lane speeds of the foes' approaches.
_FOURWAY_SPAWN: dict[str, Any] = {"ego_entry": 192.8, "foe_entry": (192.8, 192.8, 192.8),
                                  "foe_lane_speed": (13.89, 13.89, 8.0)}


@dataclass(frozen=True)
class NominalDriver:
    """The ego's own driver: wants to cross briskly, ``u_d = clip(gain (v_des − v), u_low, u_high)``."""

    v_des: float = 15.0
    gain: float = 1.0
    u_low: float = -6.0
    u_high: float = 2.5

    def __call__(self, v: float) -> float:
        return float(min(self.u_high, max(self.u_low, self.gain * (self.v_des - v))))


class Controller(Protocol):
    """What an episode needs from a supervisor: the online controller of ``hmhs.scene``."""

    def reset(self) -> None: ...

    def step(self, x: np.ndarray, u_desired: float) -> Any: ...


@dataclass
class EpisodeRecord:
    """Per-step arrays of one episode (step k: the state measured after SUMO step k).

    ``x`` (steps, 2N+2): path positions and speeds as SUMO reports them, ego first;
    ``u``/``u_desired``/``overridden``: the ego's applied and desired inputs; ``estimate``:
    per step, the controller's joint estimate (None without supervisor); ``present``: which foes
    are in the network; ``collision``: first collision involving the ego (SUMO's), or None;
    ``crossing_time``: first time the ego's front is past every ego zone (None if never);
    ``step_seconds``/``control_seconds``: wall time of SUMO's steps and of the controller.
    """

    spec: EpisodeSpec
    dt: float
    t: np.ndarray
    x: np.ndarray
    present: np.ndarray
    u: np.ndarray
    u_desired: np.ndarray
    overridden: np.ndarray
    estimate: list[Any]
    extra: list[Any]
    collision: dict[str, Any] | None
    crossing_time: float | None
    xy: np.ndarray
    step_seconds: np.ndarray
    control_seconds: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def foe_accel(self) -> np.ndarray:
        """Per-step accelerations of the foes, (v[k+1] − v[k]) / dt, shape (steps − 1, N)."""
        v = self.x[:, 3::2]
        return np.diff(v, axis=0) / self.dt


class SumoSession:
    """One libsumo simulation in this process, reused for many episodes.

    Parameters
    ----------
    dt : float
        SUMO's step length = the supervisor's sampling period (s).
    clear_after : float
        The episode ends once the ego's front is this far past its last zone (m).
    """

    _started = False

    def __init__(self, dt: float = 0.1, clear_after: float = 10.0,
                 zones_end: float | None = None, setup: Any = None,
                 junction_check: bool = False) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise field_error(ConfigError, "dt", "must be a positive number", dt)
        import libsumo

        self._ts = libsumo
        self.dt = float(dt)
        # a scenario setup (supervision.scenario_setup) drives a user's network; None: the shipped one
        self.setup = setup
        sc = None if setup is None else setup.scenario
        self.scenario = sc if sc is not None and sc.spawn is None else None
        self.paths: dict[str, RoutePath] = load_paths() if self.scenario is None else setup.paths
        self.clear_after = float(clear_after)
        self.zones_end = zones_end
        self.junction_check = bool(junction_check)
        self._added: set[str] = set()

    def _load(self, seed: int) -> None:
        sc = self.scenario
        args = (sumo_args(self.dt, seed) if sc is None else
                sumo_args(self.dt, seed, net=sc.net_file, routes=sc.sumo_routes))
        if SumoSession._started:
            self._ts.simulation.load(args[1:])
        else:
            self._ts.start(args)
            SumoSession._started = True
        self._added = set()

    def _add(self, vid: str, route: Any, type_id: str, pos: float, speed: float,
             cap: float | None = None) -> None:
        """Insert ``vid`` on a user's network: on the route from the normal lane its path position
        lies on (a route starting there, added through libsumo), on that lane, no lane changes;
        ``cap``: its maximum speed (``scenario.spawn_of``), the spawn speed clipped to it."""
        if cap is not None:
            speed = min(speed, cap)
        ts, path = self._ts, self.paths[route.id]
        normal = [i for i, ln in enumerate(path.lanes) if ln[0] != ":"]
        i = max((i for i in normal if path.offsets[i] <= pos), default=normal[0])
        j = normal.index(i)  # edge index of that lane
        rid = route.id if j == 0 else f"{route.id}@{j}"
        if rid not in self._added:
            ts.route.add(rid, list(route.edges[j:]))
            self._added.add(rid)
        lane_pos = min(max(pos - float(path.offsets[i]), 0.0), float(path.lengths[i]))
        ts.vehicle.add(vid, rid, typeID=type_id, depart="now", departPos=repr(lane_pos),
                       departSpeed=repr(speed), departLane=str(route.lanes[j]))
        ts.vehicle.setLaneChangeMode(vid, 0)
        if cap is not None:
            ts.vehicle.setMaxSpeed(vid, cap)

    def run(
        self,
        spec: EpisodeSpec,
        controller: Controller | None,
        driver: NominalDriver,
        *,
        measure: Callable[[np.ndarray, int], np.ndarray] | None = None,
        record_xy: bool = False,
    ) -> EpisodeRecord:
        """Run one episode; ``controller=None`` lets the nominal driver act unsupervised.

        ``measure(x_true, k)`` returns the measured state (an error model); default: exact.
        With ``junction_check`` every step's ``vehicle.getJunctionFoes`` of the ego (SUMO's own
        conflicts ahead, within 100 m) is compared with the zones (``info["junction_check"]``:
        conflicts reported, and those not covered: a foe without a zone, or SUMO's entry-exit
        interval of either vehicle disjoint from that foe's zone; ``max_beyond_m``: how far SUMO's
        lane-outline area reaches beyond the body-based zone).
        """
        ts, dt = self._ts, self.dt
        self._load(spec.seed)
        sc = self.scenario
        foe_routes = FOE_ROUTES if sc is None else sc.foe_route_ids
        ego_path = self.paths[EGO_ROUTE]
        foe_paths = [self.paths[r] for r in foe_routes]
        ids = ["ego"] + [f"foe{i + 1}" for i in range(len(foe_routes))]  # foe1.. = agents 1..N
        if sc is None:
            ts.vehicle.add("ego", EGO_ROUTE, typeID="ego", depart="now",
                           departPos=repr(spec.ego_pos), departSpeed=repr(spec.ego_speed))
            ts.vehicle.setSpeedMode("ego", 0)
            for i, route in enumerate(foe_routes):
                ts.vehicle.add(ids[i + 1], route, typeID=spec.foe_types[i], depart="now",
                               departPos=repr(spec.foe_pos[i]), departSpeed=repr(spec.foe_speed[i]))
        else:
            self._add("ego", sc.ego, "ego", spec.ego_pos, spec.ego_speed)
            ts.vehicle.setSpeedMode("ego", 0)
            caps = self.setup.spawn["foe_speed_cap"]
            for i, route in enumerate(sc.foes):
                self._add(ids[i + 1], route, spec.foe_types[i], spec.foe_pos[i], spec.foe_speed[i],
                          caps[i])
        ts.simulationStep()  # inserts (vehicles do not move in their insertion step)
        if controller is not None:
            controller.reset()
        zones_end = self.zones_end if self.zones_end is not None else ego_path.junction[1]
        steps = int(round(spec.duration / dt))
        n = len(ids)
        x = np.full((steps + 1, 2 * n), np.nan)
        xy = np.full((steps + 1, n, 3), np.nan) if record_xy else np.zeros((0, n, 3))
        present = np.zeros((steps + 1, n - 1), dtype=bool)
        u = np.full(steps, np.nan)
        ud = np.full(steps, np.nan)
        over = np.zeros(steps, dtype=bool)
        est: list[Any] = []
        extra: list[Any] = []
        step_s = np.zeros(steps)
        ctl_s = np.zeros(steps)
        collision = None
        crossing = None
        last = np.zeros(2 * n)
        paths = [ego_path, *foe_paths]
        # on a user's network a foe that has left it (its route ended) is past its zone: its
        # position is reported beyond the zone's end (the shipped routes end far beyond)
        gone = (None if sc is None else
                [max(p.length, z.agent[1]) + 1.0 for p, z in zip(foe_paths, self.setup.zones, strict=True)])
        jc = {"conflicts": 0, "uncovered": 0, "unknown_foe": 0, "foe_distance_unknown": 0,
              "max_beyond_m": 0.0}

        def read(k: int) -> bool:
            alive = set(ts.vehicle.getIDList())
            if "ego" not in alive:
                return False
            for j, vid in enumerate(ids):
                if vid in alive:
                    lane, pos = ts.vehicle.getLaneID(vid), ts.vehicle.getLanePosition(vid)
                    last[2 * j] = paths[j].position(lane, pos)
                    last[2 * j + 1] = ts.vehicle.getSpeed(vid)
                    if j:
                        present[k, j - 1] = True
                    if record_xy:
                        px, py = ts.vehicle.getPosition(vid)
                        xy[k, j] = (px, py, ts.vehicle.getAngle(vid))
                elif gone is not None and j:
                    last[2 * j] = max(last[2 * j], gone[j - 1])
                # a foe that has left the network keeps its last state (it is past its zone)
            x[k] = last
            if self.junction_check:
                check(k)
            return True

        def check(k: int) -> None:
            # SUMO's conflict area is where the two lanes' outlines overlap (lane widths), the
            # zones where the two bodies can touch (vehicle widths): on lanes wider than the
            # vehicles SUMO's area may reach beyond a zone (``max_beyond_m``); a conflict is
            # covered when its foe has a zone that SUMO's area meets on both paths
            zones = self.setup.zones
            for f in ts.vehicle.getJunctionFoes("ego", 100.0):
                foe, e_in, f_in, e_out, f_out = f[0], f[1], f[2], f[3], f[4]
                jc["conflicts"] += 1
                if foe not in ids[1:]:
                    jc["unknown_foe"] += 1
                    jc["uncovered"] += 1
                    continue
                i = ids.index(foe) - 1
                z, pe, pf = zones[i], x[k, 0], x[k, 2 + 2 * i]
                ea, eb = pe + e_in, pe + e_out
                beyond = max(z.ego[0] - ea, eb - z.ego[1], 0.0)
                uncovered = eb < z.ego[0] or ea > z.ego[1]
                if abs(f_in) < _NO_DISTANCE and abs(f_out) < _NO_DISTANCE:  # else not a distance
                    fa, fb = pf + f_in, pf + f_out
                    beyond = max(beyond, z.agent[0] - fa, fb - z.agent[1])
                    uncovered = uncovered or fb < z.agent[0] or fa > z.agent[1]
                else:
                    jc["foe_distance_unknown"] += 1
                jc["max_beyond_m"] = max(jc["max_beyond_m"], float(beyond))
                jc["uncovered"] += int(uncovered)

        read(0)
        k_end = steps
        for k in range(steps):
            xm = x[k] if measure is None else measure(x[k], k)
            ud[k] = driver(float(xm[1]))
            t0 = time.perf_counter()
            if controller is None:
                u[k] = ud[k]
                est.append(None)
                extra.append(None)
            else:
                res = controller.step(xm, ud[k])
                u[k] = float(res.u)
                over[k] = bool(res.overridden)
                est.append(getattr(res, "estimate", None))
                keys = ("in_capture", "margin", "flags", "delta")
                extra.append({a: getattr(res, a) for a in keys if hasattr(res, a)})
            t1 = time.perf_counter()
            ts.vehicle.setAcceleration("ego", u[k], dt)
            ts.simulationStep()
            t2 = time.perf_counter()
            ctl_s[k], step_s[k] = t1 - t0, t2 - t1
            if not read(k + 1):
                k_end = k + 1
                break
            if crossing is None and x[k + 1, 0] >= zones_end:
                crossing = (k + 1) * dt
            for c in ts.simulation.getCollisions():
                if "ego" in (c.collider, c.victim):
                    other = c.victim if c.collider == "ego" else c.collider
                    collision = {
                        "time": (k + 1) * dt, "with": other, "type": c.type, "lane": c.lane,
                        "foe_type": spec.foe_types[ids.index(other) - 1] if other in ids[1:] else None,
                    }
                    break
            if collision is not None or x[k + 1, 0] >= zones_end + self.clear_after:
                k_end = k + 1
                break
        return EpisodeRecord(
            spec=spec, dt=dt, t=np.arange(k_end + 1) * dt, x=x[: k_end + 1],
            present=present[: k_end + 1], u=u[:k_end], u_desired=ud[:k_end], overridden=over[:k_end],
            estimate=est[:k_end], extra=extra[:k_end], collision=collision, crossing_time=crossing,
            xy=xy[: k_end + 1], step_seconds=step_s[:k_end], control_seconds=ctl_s[:k_end],
            info={"junction_check": jc} if self.junction_check else {},
        )
