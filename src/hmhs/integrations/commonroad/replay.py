"""Take-over log replay: one recorded car becomes the supervised ego, every other obstacle replays.

The non-reactive replay the field uses: the recorded obstacles move exactly as recorded (they
cannot react to the ego), the taken-over car starts from its recorded first state on its
recorded path and is driven by a desired-input policy through the supervisor.

Each step of ``dt`` (the recording's step):

1. *Sensing* (what a sensor gives): every recorded vehicle with a conflict zone with the ego
   (:mod:`hmhs.integrations.commonroad.model`) and present at this step contributes its path
   coordinate (the arc length of its current position on its path) and its speed; a vehicle
   whose record has ended has left the map and is placed beyond its zones. The ego's future is
   its own plan; no recorded vehicle's future position or speed is read.
2. *Decision*: ``hmhs.scene.SceneController.step`` (estimates, model monitor with envelope
   fallback, supervisor). When a new vehicle appears the scene is rebuilt with it and the
   controller starts again from every agent's initial estimate (all modes: the most
   conservative one), because the scene's agents are fixed. A vehicle whose recorded speed
   leaves what the band of its estimate allows over a step (a driver estimated {b} who sets off
   again: the chain a -> c -> b has no way back, and the monitor's hull test cannot see it)
   loses its detection for the rest of the episode (all modes; the scene is rebuilt). A vehicle
   the monitor flagged keeps the envelope as its bounds across rebuilds.
3. *Desired input* ("aggressive"): the Intelligent Driver Model towards the ego's speed cap
   (its recorded maximum speed) with maximum acceleration ``u_H``, gap to the nearest vehicle
   ahead on the ego's path (any recorded obstacle whose centre lies in the ego's corridor,
   heading within 45°, cyclists included); ``T = 1 s``, ``s0 = 2 m``, comfortable braking 3 m/s².
4. *Collision check* on the true rectangles (recorded centre, heading, length and width of
   every obstacle present, the ego's pose from its path) with the separating-axis test. The
   first contact ends the episode and is classified (:data:`CLASSES`).

Supervisors: ``"hmhs"`` (the above), ``"none"`` (the desired input alone: the control).

Examples
--------
>>> from hmhs.integrations.commonroad.replay import CLASSES
>>> CLASSES[:2]
('zone (modelled vehicle)', 'rear-end by replayed follower')
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, field_error
from hmhs.geometry import rectangle_corners, rectangles_overlap
from hmhs.integrations.commonroad.model import EGO_U, PAPER_BANDS, Bands, TrackPath, pair_zones, scene_for

__all__ = ["CLASSES", "Episode", "Recording", "prepare", "run_takeover", "takeover_candidates"]

#: Collision classes (first contact of an episode).
#: - zone: with a vehicle the supervisor models (it has a zone with the ego), not from behind;
#: - rear-end by replayed follower: a vehicle behind the ego, same direction, hits it (a replayed
#:   car cannot brake for an ego that drives differently from the recorded one);
#: - ego into leader: the ego runs into a vehicle ahead in its lane (car following);
#: - vehicle not modelled: a vehicle without a zone with the ego;
#: - not modelled (pedestrian/cyclist/static): any contact with a pedestrian, a bicycle or a
#:   static obstacle.
CLASSES: tuple[str, ...] = ("zone (modelled vehicle)", "rear-end by replayed follower", "ego into leader",
                            "vehicle not modelled", "not modelled (pedestrian/cyclist/static)")
SUPERVISORS: tuple[str, ...] = ("hmhs", "none")
#: IDM parameters of the desired input: time gap (s), minimum gap (m), comfortable braking (m/s²).
IDM_T, IDM_S0, IDM_B = 1.0, 2.0, 3.0
#: A recorded vehicle joins the supervisor's scene at its sample SETTLE (0-based): in the converted
#: recordings the first samples break position/speed consistency (arc length against the integral
#: of the recorded speed: up to 3.6 m off over the first step, 0.18 m over the next two, below
#: 0.11 m afterwards), which the measured controller's consistency check would flag.
SETTLE: int = 3
#: An episode runs at most this long after the taken-over car's recorded end (s).
EXTRA_TIME: float = 30.0


@dataclass
class Recording:
    """A scenario prepared for take-overs: paths of every obstacle, zones of every vehicle pair."""

    scenario: Any
    paths: dict[int, TrackPath]
    zones: dict[tuple[int, int], tuple[Any, ...]]
    tracks: dict[int, Any]
    vmax: float = field(default=0.0)


def prepare(scenario: Any) -> Recording:
    """Paths and pair zones of a :class:`~hmhs.integrations.commonroad.reader.RecordedScenario`."""
    paths = {t.id: TrackPath.from_samples(t.xy, t.heading) for t in scenario.tracks}
    zones = pair_zones(scenario, paths)
    vmax = max(float(np.max(t.speed)) for t in scenario.vehicles)
    return Recording(scenario, paths, zones, {t.id: t for t in scenario.tracks},
                     float(math.ceil(vmax + 1.0)))


def takeover_candidates(rec: Recording) -> list[int]:
    """Ids of the recorded vehicles with at least one conflict zone with a vehicle recorded at
    the same time: each becomes the ego of one take-over episode."""
    return sorted({e for (e, _a) in rec.zones})


@dataclass
class Episode:
    """Result of one take-over episode (per-step arrays for figures when ``record``)."""

    ego: int
    supervisor: str
    steps: int = 0
    collision: bool = False
    collision_class: str | None = None
    collision_with: int | None = None
    collision_time: float | None = None
    hit_flagged: bool = False
    hit_inside_model: bool = False
    completed: bool = False
    time: float | None = None
    recorded_time: float = 0.0
    overrides: int = 0
    agents: int = 0
    rebuilds: int = 0
    estimate_fallbacks: int = 0
    flagged_agents: int = 0
    trace: dict[str, Any] | None = None

    @property
    def time_lost(self) -> float | None:
        return None if self.time is None else self.time - self.recorded_time


def _idm(v: float, vmax: float, gap: float, v_lead: float) -> float:
    a = EGO_U[1]
    free = 1.0 - (v / max(vmax, 0.1)) ** 4
    if not math.isfinite(gap):
        return a * free
    s_star = IDM_S0 + max(0.0, v * IDM_T + v * (v - v_lead) / (2.0 * math.sqrt(a * IDM_B)))
    return a * (free - (s_star / max(gap, 0.1)) ** 2)


def _leader(ego_xy: np.ndarray, ego_h: float, ego_size: tuple[float, float], path: TrackPath, p0: float,
            others: list[tuple[Any, int]]) -> tuple[float, float]:
    """Gap (m, bumper to bumper along the ego's path) and speed of the nearest vehicle ahead in the
    ego's corridor; ``(inf, 0)`` if none."""
    best, v_lead = math.inf, 0.0
    c, s = math.cos(ego_h), math.sin(ego_h)
    for t, k in others:
        d = t.xy[k] - ego_xy
        ahead = d[0] * c + d[1] * s
        if ahead <= 0 or ahead > 120.0:
            continue
        if abs(math.remainder(float(t.heading[k]) - ego_h, 2 * math.pi)) > math.radians(45.0):
            continue
        # lateral offset from the ego's path at the point level with the other's centre
        q, hq = path.pose(p0 + ahead)
        n = t.xy[k] - q
        lat = abs(-math.sin(float(hq)) * n[0] + math.cos(float(hq)) * n[1])
        if lat > 0.5 * (ego_size[1] + t.width) + 0.3:
            continue
        gap = ahead - 0.5 * (ego_size[0] + t.length)
        if gap < best:
            best, v_lead = gap, float(t.speed[k])
    return best, v_lead


def _left_estimate(rec: Recording, scene: Any, present: list[int], last_est: dict[int, frozenset[str]],
                   unaware: set[int], k: int, dt: float) -> list[int]:
    """Agents whose recorded speed over the step ending at ``k`` left every speed the band of
    their estimate allows (``Reach(q̂)``, Lemma 1; speeds saturated to ``[0, vmax]``): the chain's
    estimate is then wrong (a driver braked, was estimated {b}, and accelerates again), which the
    hull test of :class:`hmhs.monitor.ModelMonitor` cannot see."""
    out = []
    if scene is None:
        return out
    for i, a in enumerate(present):
        t = rec.tracks[a]
        if a in unaware or a not in last_est or not (t.first < k <= t.last):
            continue
        lo, hi = scene.accel_bounds[i][last_est[a]]
        vmax = scene.agents[i].dynamics.vmax
        v0, v1 = min(float(t.speed[k - t.first - 1]), vmax), min(float(t.speed[k - t.first]), vmax)
        top = min(vmax, max(0.0, v0 + hi * dt))
        bottom = min(vmax, max(0.0, v0 + lo * dt))
        tol = 1e-9 * max(1.0, vmax)
        if v1 > top + tol or v1 < bottom - tol:
            out.append(a)
    return out


def _inside_model(t: Any, j: int, bands: Bands, dt: float, vmax: float) -> bool:
    """Whether vehicle ``t``'s recorded speeds up to its sample ``j`` pass the model monitor's
    tests for ``bands`` (exact readings): its recorded motion stayed inside the model."""
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.monitor import ModelMonitor

    mon = ModelMonitor(LongitudinalDynamics(0.0, vmax), list(bands.bands().values()), dt,
                       window=max(1, int(round(bands.window / dt))))
    mon.reset(1)
    for k in range(j + 1):
        mon.update([min(float(t.speed[k]), vmax)], time=k * dt)
    return not bool(mon.violated[0])


def _classify(ego_xy: np.ndarray, ego_h: float, other: Any, k: int, modelled: bool) -> str:
    if not other.is_vehicle:
        return CLASSES[4]
    d = other.xy[k] - ego_xy
    along = d[0] * math.cos(ego_h) + d[1] * math.sin(ego_h)
    same = abs(math.remainder(float(other.heading[k]) - ego_h, 2 * math.pi)) < math.radians(45.0)
    if same and along < 0:
        return CLASSES[1]
    if same and along > 0 and not modelled:
        return CLASSES[2]
    return CLASSES[0] if modelled else CLASSES[3]


def run_takeover(rec: Recording, ego_id: int, *, supervisor: str = "hmhs", bands: Bands = PAPER_BANDS,
                 monitor: bool = True, record: bool = False, detect: bool = True) -> Episode:
    """One take-over episode of ``ego_id`` (module docstring); ``detect=False``: the mode-unaware
    supervisor (estimates stay all modes, :func:`~hmhs.integrations.commonroad.model.scene_for`)."""
    if supervisor not in SUPERVISORS:
        raise field_error(ConfigError, "supervisor", f"must be one of {list(SUPERVISORS)}", supervisor)
    sc = rec.scenario
    dt = sc.dt
    ego = rec.tracks[ego_id]
    path = rec.paths[ego_id]
    size = (ego.length, ego.width)
    vmax_e = max(float(np.max(ego.speed)), 1.0)
    partners = [a for (e, a) in rec.zones if e == ego_id]
    end = min(sc.steps - 1, ego.last + int(round(EXTRA_TIME / dt)))
    ep = Episode(ego_id, supervisor, recorded_time=(ego.last - ego.first) * dt, agents=len(partners))
    p0, v0 = 0.0, min(float(ego.speed[0]), vmax_e)
    present: list[int] = []
    ctl = None
    flagged: set[int] = set()
    unaware: set[int] = set()  # agents whose speed left the band of their estimate: no detection
    last_est: dict[int, frozenset[str]] = {}
    scene = None
    others_all = [t for t in sc.tracks if t.id != ego_id]
    tr: dict[str, list[Any]] = {k: [] for k in ("t", "p0", "v0", "u", "ud", "overridden", "xy", "h",
                                                  "agents", "flags")}
    for k in range(ego.first, end + 1):
        here = [(t, k - t.first) for t in others_all if t.first <= k <= t.last]
        xy, h = path.pose(p0)
        h = float(h)
        # collision on the true rectangles, at this sampled state
        if here:
            rect_e = rectangle_corners(xy, np.array(h), size[0], size[1], size[0] / 2)
            oth = np.array([t.xy[j] for t, j in here])
            oh = np.array([t.heading[j] for t, j in here])
            ol = np.array([t.length for t, _ in here])
            ow = np.array([t.width for t, _ in here])
            hits = rectangles_overlap(rect_e, rectangle_corners(oth, oh, ol, ow, ol / 2))
            if hits.any():
                t, j = here[int(np.argmax(hits))]
                ep.collision, ep.collision_with = True, t.id
                ep.collision_class = _classify(xy, h, t, j, t.id in partners)
                ep.collision_time = (k - ego.first) * dt
                ep.hit_flagged = t.id in flagged
                ep.hit_inside_model = t.is_vehicle and _inside_model(t, j, bands, sc.dt, rec.vmax)
                break
        if p0 >= path.length - 1e-9:
            ep.completed, ep.time = True, (k - ego.first) * dt
            break
        gap, v_lead = _leader(xy, h, size, path, p0, here)  # cyclists ahead too: a sensor sees them
        ud = float(np.clip(_idm(v0, vmax_e, gap, v_lead), *EGO_U))
        u, over = ud, False
        if supervisor == "hmhs":
            now = [a for a in partners if rec.tracks[a].first + SETTLE <= k]
            back = _left_estimate(rec, scene, present, last_est, unaware, k, dt) if detect else []
            if back:  # it drove outside the band of its estimate (e.g. b -> a): all modes from now on
                unaware.update(back)
                ep.estimate_fallbacks += len(back)
            if now and (now != present or back):
                present = now
                scene = scene_for([str(a) for a in present], [rec.zones[(ego_id, a)] for a in present],
                                  bands, vmax_e, rec.vmax, dt, monitor=monitor,
                                  detect=[detect and a not in unaware for a in present],
                                  distrusted=[a in flagged for a in present])  # flags survive rebuilds
                ctl = scene.controller()
                ctl.reset()
                ep.rebuilds += 1
                last_est = {}
            if ctl is not None:
                x = [p0, v0]
                for a in present:
                    t = rec.tracks[a]
                    if k <= t.last:
                        j = k - t.first
                        x += [float(rec.paths[a].coords[j]), min(float(t.speed[j]), rec.vmax)]
                    else:  # left the map (beyond its zones): goes on at its last speed, so that
                        # its readings stay consistent with the model (no monitor flag)
                        v_last = min(float(t.speed[-1]), rec.vmax)
                        x += [float(rec.paths[a].coords[-1]) + v_last * (k - t.last) * dt, v_last]
                step = ctl.step(np.array(x), ud)
                u, over = step.u, step.overridden
                last_est = dict(zip(present, step.estimate, strict=True))
                for i, f in enumerate(ctl.model_violations):
                    if f:
                        flagged.add(present[i])
        ep.overrides += int(over)
        if record:
            tr["t"].append((k - ego.first) * dt)
            tr["p0"].append(p0)
            tr["v0"].append(v0)
            tr["u"].append(u)
            tr["ud"].append(ud)
            tr["overridden"].append(over)
            tr["xy"].append(xy)
            tr["h"].append(h)
            tr["agents"].append(len(present))
            tr["flags"].append(len(flagged))
        # the ego's longitudinal dynamics (k1 = 1, k2 = k3 = 0), exact over the step
        v1 = min(max(v0 + u * dt, 0.0), vmax_e)
        if u != 0 and v1 != v0 + u * dt:  # saturated inside the step
            ts = (v1 - v0) / u
            p0 += v0 * ts + 0.5 * u * ts * ts + v1 * (dt - ts)
        else:
            p0 += v0 * dt + 0.5 * u * dt * dt
        v0 = v1
        ep.steps += 1
    ep.flagged_agents = len(flagged)
    if record:
        ep.trace = {key: np.asarray(v) for key, v in tr.items()}
        ep.trace["first_step"] = ego.first
    return ep


#: Size (m) of the planning problem's ego (a planning problem has no shape): length, width.
PROBLEM_SIZE: tuple[float, float] = (4.5, 1.8)
#: Id of the planning problem's ego in a :class:`Recording` built by :func:`with_problem`.
PROBLEM_EGO: int = -1


def _contains(poly: np.ndarray, xy: np.ndarray) -> bool:
    from matplotlib.path import Path as MplPath

    return bool(MplPath(poly).contains_point(xy))


def problem_route(scenario: Any, problem: Any) -> list[int]:
    """Lanelet ids from the lanelet holding the problem's initial position to one holding its
    goal's centre, along successors (breadth-first: fewest lanelets). ConfigError (one line) if
    there is none."""
    from collections import deque

    if problem.goal_polygon is None:
        raise ConfigError(f"SCENARIO: planning problem {problem.id}: its goal has no position")
    goal = problem.goal_polygon[:-1].mean(axis=0)
    poly = {ln.id: np.vstack([ln.left, ln.right[::-1]]) for ln in scenario.lanelets}
    start = [i for i, p in poly.items() if _contains(p, problem.xy)]
    ends = {i for i, p in poly.items() if _contains(p, goal)}
    if not start or not ends:
        raise ConfigError(f"SCENARIO: planning problem {problem.id}: its "
                          f"{'initial position' if not start else 'goal'} is on no lanelet")
    prev: dict[int, int | None] = {s: None for s in start}
    queue = deque(start)
    while queue:
        i = queue.popleft()
        if i in ends:
            route = [i]
            while prev[route[-1]] is not None:
                route.append(prev[route[-1]])  # type: ignore[arg-type]
            return route[::-1]
        for j in scenario.lanelet(i).successors:
            if j not in prev and j in poly:
                prev[j] = i
                queue.append(j)
    raise ConfigError(f"SCENARIO: planning problem {problem.id}: no lanelet route from its initial "
                      "position to its goal")


def with_problem(rec: Recording, problem: Any) -> tuple[Recording, int | None]:
    """``rec`` with the planning problem's ego added as vehicle :data:`PROBLEM_EGO`: its path
    along the lanelet route's centre lines (:func:`problem_route`) from the point nearest to its
    initial position to the point nearest to the goal's centre, its speed cap the 95th percentile
    of the recorded vehicles' speeds (at least its initial speed). A recorded vehicle within 1 m
    of the initial position at the initial step is the recorded driver of the problem: it is
    removed from the replay and returned (its recorded time is the reference), else None."""
    import dataclasses

    from hmhs.integrations.commonroad.model import derive_zones
    from hmhs.integrations.commonroad.reader import Track

    sc = rec.scenario
    route = problem_route(sc, problem)
    pts = np.vstack([sc.lanelet(i).center if k == 0 else sc.lanelet(i).center[1:]
                     for k, i in enumerate(route)])
    dense = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / 0.5)))
        dense += [a + (b - a) * f for f in np.linspace(0, 1, n + 1)[1:]]
    pts = np.array(dense)
    i0 = int(np.argmin(np.linalg.norm(pts - problem.xy, axis=1)))
    goal = problem.goal_polygon[:-1].mean(axis=0)
    i1 = int(np.argmin(np.linalg.norm(pts - goal, axis=1)))
    if i1 <= i0 + 1:
        raise ConfigError(f"SCENARIO: planning problem {problem.id}: its goal is not ahead of it on "
                          "the route")
    pts = pts[i0:i1 + 1]
    head = np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0]))
    head = np.unwrap(np.concatenate([head, head[-1:]]))
    recorded = None
    for t in sc.vehicles:
        at = problem.step - t.first
        if 0 <= at <= t.last - t.first and np.linalg.norm(t.xy[at] - problem.xy) < 1.0:
            recorded = t.id
    speeds = np.concatenate([t.speed for t in sc.vehicles])
    vcap = max(float(np.quantile(speeds, 0.95)), problem.speed, 1.0)
    steps = np.arange(problem.step, sc.steps)
    ego = Track(PROBLEM_EGO, "car", PROBLEM_SIZE[0], PROBLEM_SIZE[1], steps,
                np.repeat(pts[:1], len(steps), axis=0), np.r_[problem.speed, np.full(len(steps) - 1, vcap)],
                np.full(len(steps), head[0]))
    path = TrackPath(pts, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]),
                     head, np.zeros(len(steps)))
    tracks = [t for t in sc.tracks if t.id != recorded] + [ego]
    paths = {**{k: v for k, v in rec.paths.items() if k != recorded}, PROBLEM_EGO: path}
    zones = {k: v for k, v in rec.zones.items() if recorded not in k}
    for t in sc.vehicles:
        if t.id == recorded or t.last < problem.step:
            continue
        zs = derive_zones(path, PROBLEM_SIZE, rec.paths[t.id], (t.length, t.width))
        if zs:
            zones[(PROBLEM_EGO, t.id)] = zs
    new_sc = dataclasses.replace(sc, tracks=tuple(tracks))
    return Recording(new_sc, paths, zones, {t.id: t for t in tracks}, rec.vmax), recorded


def run_problem(rec: Recording, problem: Any, *, supervisor: str = "hmhs", bands: Bands = PAPER_BANDS,
                record: bool = False) -> Episode:
    """The planning-problem episode: the problem's ego from its initial state along its lanelet
    route to its goal (:func:`with_problem`), supervised, every recorded obstacle replayed;
    ``time_lost`` against the problem's recorded driver where there is one (else None)."""
    rec2, recorded = with_problem(rec, problem)
    ep = run_takeover(rec2, PROBLEM_EGO, supervisor=supervisor, bands=bands, record=record)
    if recorded is not None:
        t = rec.tracks[recorded]
        ep.recorded_time = (t.last - t.first) * rec.scenario.dt
    else:
        ep.recorded_time = math.nan
    return ep
