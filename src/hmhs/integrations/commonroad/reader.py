"""Read a CommonRoad scenario (XML) into plain arrays: the lanelet map, every recorded obstacle's
track and the planning problems.

The file is user input: it is read through :func:`hmhs.safeio.read_regular` (regular file, at
most :data:`MAX_SCENARIO_BYTES`), a document type or entity declaration (the way to an XML
"billion laughs" bomb or an external entity) is refused before anything parses it, and
whatever ``commonroad-io`` raises on a malformed file becomes one line naming the argument.
``commonroad-io`` reports the 2020a format's ``successorStraight``-style intersection fields
through its logger and may print; both are captured here (a library prints nothing).

Examples
--------
>>> from hmhs.integrations.commonroad.reader import reject_declarations
>>> reject_declarations(b'<?xml version="1.0"?><commonRoad/>', "SCENARIO")
>>> reject_declarations(b'<!DOCTYPE x [<!ENTITY a "aa">]><commonRoad/>', "SCENARIO")
Traceback (most recent call last):
...
hmhs.errors.ConfigError: SCENARIO: refusing an XML document type or entity declaration (<!DOCTYPE); ...
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmhs.errors import ConfigError
from hmhs.safeio import read_regular

__all__ = ["MAX_SCENARIO_BYTES", "Lanelet", "PlanningProblem", "RecordedScenario", "Track",
           "VEHICLE_TYPES", "load", "reject_declarations"]

#: Largest scenario file read (bytes): the recordings hmhs is measured on are 0.7-2.3 MB.
MAX_SCENARIO_BYTES: int = 64 << 20
#: Most obstacles and most time steps of one scenario (the recordings: 100 and 301).
MAX_OBSTACLES: int = 5000
MAX_STEPS: int = 100_000
#: Obstacle types hmhs models as hidden-mode vehicles (CommonRoad ``ObstacleType`` values).
VEHICLE_TYPES: frozenset[str] = frozenset({"car", "truck", "bus", "priorityVehicle", "taxi"})

_DECLARATION = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


@dataclass(frozen=True)
class Track:
    """One recorded obstacle: its type, size and sampled motion.

    ``steps`` (K,) are the scenario's time steps, ``xy`` (K, 2) the centre of its shape,
    ``speed`` (K,) m/s, ``heading`` (K,) rad. A circle of radius r (pedestrians) is represented by
    the square of side 2 r around it (it contains the circle: a contact with the circle is a
    contact with the square). A static obstacle is a track of kind ``"static <type>"`` standing
    at its position at every step (never a modelled vehicle).
    """

    id: int
    kind: str
    length: float
    width: float
    steps: np.ndarray
    xy: np.ndarray
    speed: np.ndarray
    heading: np.ndarray

    @property
    def is_vehicle(self) -> bool:
        return self.kind in VEHICLE_TYPES

    @property
    def first(self) -> int:
        return int(self.steps[0])

    @property
    def last(self) -> int:
        return int(self.steps[-1])


@dataclass(frozen=True)
class Lanelet:
    """One lanelet: centre, left and right boundary polylines, successors, and whether a
    right-of-way (``"priority"``) or yield / stop sign (``"yield"``) stands on it."""

    id: int
    center: np.ndarray
    left: np.ndarray
    right: np.ndarray
    successors: tuple[int, ...]
    predecessors: tuple[int, ...]
    sign: str | None = None


@dataclass(frozen=True)
class PlanningProblem:
    """A planning problem: initial state (centre, speed, heading, time step) and the goal's
    position as a polygon (None when the goal has no position) and its time-step interval."""

    id: int
    xy: np.ndarray
    speed: float
    heading: float
    step: int
    goal_polygon: np.ndarray | None
    goal_steps: tuple[int, int] | None


@dataclass(frozen=True)
class RecordedScenario:
    """A CommonRoad scenario as arrays (module docstring)."""

    name: str
    dt: float
    steps: int
    lanelets: tuple[Lanelet, ...]
    tracks: tuple[Track, ...]
    problems: tuple[PlanningProblem, ...]
    intersections: int = 0
    _index: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def lanelet(self, lanelet_id: int) -> Lanelet:
        if not self._index:
            self._index.update({ln.id: ln for ln in self.lanelets})
        return self._index[lanelet_id]

    @property
    def vehicles(self) -> tuple[Track, ...]:
        return tuple(t for t in self.tracks if t.is_vehicle)


def reject_declarations(data: bytes, name: str) -> None:
    """Refuse ``data`` holding ``<!DOCTYPE`` or ``<!ENTITY`` (one ``ConfigError`` line)."""
    m = _DECLARATION.search(data)
    if m is not None:
        raise ConfigError(f"{name}: refusing an XML document type or entity declaration "
                          f"(<!{m.group(1).decode().upper()}); a CommonRoad file has none")


def _shape(obstacle: Any) -> tuple[float, float]:
    shape = obstacle.obstacle_shape
    if hasattr(shape, "length") and hasattr(shape, "width"):
        return float(shape.length), float(shape.width)
    if hasattr(shape, "radius"):
        return 2.0 * float(shape.radius), 2.0 * float(shape.radius)
    # a polygon: its bounding box in the obstacle's frame
    v = np.asarray(shape.vertices, dtype=float)
    return float(np.ptp(v[:, 0])), float(np.ptp(v[:, 1]))


def _track(obstacle: Any, dt: float) -> Track:
    states = [obstacle.initial_state]
    pred = obstacle.prediction
    if pred is not None and hasattr(pred, "trajectory"):
        states += list(pred.trajectory.state_list)
    steps = np.array([int(s.time_step) for s in states])
    xy = np.array([np.asarray(s.position, dtype=float) for s in states])
    heading = np.array([float(getattr(s, "orientation", 0.0) or 0.0) for s in states])
    speed = np.array([float(getattr(s, "velocity", math.nan)) for s in states])
    if not np.all(np.isfinite(speed)):  # no recorded speed: finite differences of positions
        d = np.linalg.norm(np.diff(xy, axis=0), axis=1) / dt
        speed = np.concatenate([d[:1], d]) if len(d) else np.zeros(1)
    length, width = _shape(obstacle)
    return Track(int(obstacle.obstacle_id), str(obstacle.obstacle_type.value), length, width,
                 steps, xy, np.abs(speed), np.unwrap(heading))


def _static(obstacle: Any, last: int) -> Track:
    s = obstacle.initial_state
    length, width = _shape(obstacle)
    n = last + 1
    kind = str(obstacle.obstacle_type.value)
    return Track(int(obstacle.obstacle_id), f"static {kind}", length, width, np.arange(n),
                 np.repeat(np.asarray(s.position, dtype=float)[None, :], n, axis=0), np.zeros(n),
                 np.full(n, float(getattr(s, "orientation", 0.0) or 0.0)))


def _sign(lanelet: Any, network: Any) -> str | None:
    names = set()
    for sid in lanelet.traffic_signs:
        sign = network.find_traffic_sign_by_id(sid)
        for el in getattr(sign, "traffic_sign_elements", ()):
            names.add(getattr(el.traffic_sign_element_id, "name", ""))
    if names & {"YIELD", "STOP"}:
        return "yield"
    if names & {"RIGHT_OF_WAY", "PRIORITY"}:
        return "priority"
    return None


def _problem(pid: int, pp: Any) -> PlanningProblem:
    s = pp.initial_state
    poly, steps = None, None
    goals = list(pp.goal.state_list)
    if goals:
        g = goals[0]
        pos = getattr(g, "position", None)
        shp = getattr(pos, "shapely_object", None)
        if shp is not None and hasattr(shp, "exterior"):
            poly = np.asarray(shp.exterior.coords, dtype=float)
        ts = getattr(g, "time_step", None)
        if ts is not None and hasattr(ts, "start"):
            steps = (int(ts.start), int(ts.end))
    return PlanningProblem(int(pid), np.asarray(s.position, dtype=float), float(s.velocity),
                           float(s.orientation), int(s.time_step), poly, steps)


def load(path: str | Path, *, name: str = "SCENARIO", limit: int = MAX_SCENARIO_BYTES) -> RecordedScenario:
    """Read the CommonRoad XML file ``path`` (module docstring); ``name`` is the argument named in
    errors.

    Raises
    ------
    ConfigError
        One line naming ``name``: unreadable, too large, a DOCTYPE/ENTITY declaration, not a
        CommonRoad file, too many obstacles or steps, no vehicle.
    """
    data = read_regular(path, limit=limit, field=name, follow=True)
    reject_declarations(data, name)
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        raise ConfigError(f"{name}: commonroad-io is not installed "
                          "(pip install 'hmhs[commonroad]')") from None
    log = logging.getLogger("commonroad")
    level, propagate = log.level, log.propagate
    log.setLevel(logging.CRITICAL + 1)
    log.propagate = False
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                scenario, problems = CommonRoadFileReader(data).open()
            except Exception as exc:  # noqa: BLE001 - any failure of the parser is bad input
                why = " ".join(str(exc).split())[:160] or type(exc).__name__
                raise ConfigError(f"{name}: not a readable CommonRoad scenario ({why})") from None
            dt = float(scenario.dt)
            if not (math.isfinite(dt) and dt > 0):
                raise ConfigError(f"{name}: timeStepSize must be > 0 (got {dt!r})")
            obstacles = list(scenario.dynamic_obstacles)
            if len(obstacles) > MAX_OBSTACLES:
                raise ConfigError(f"{name}: {len(obstacles)} obstacles, over the cap of {MAX_OBSTACLES}")
            try:
                tracks = tuple(_track(o, dt) for o in obstacles)
                statics = list(scenario.static_obstacles)
                net = scenario.lanelet_network
                lanelets = tuple(
                    Lanelet(int(ln.lanelet_id), np.asarray(ln.center_vertices, dtype=float),
                            np.asarray(ln.left_vertices, dtype=float),
                            np.asarray(ln.right_vertices, dtype=float),
                            tuple(int(x) for x in ln.successor), tuple(int(x) for x in ln.predecessor),
                            _sign(ln, net))
                    for ln in net.lanelets)
                probs = tuple(_problem(pid, pp) for pid, pp in problems.planning_problem_dict.items())
                n_inter = len(net.intersections)
            except (AttributeError, TypeError, ValueError, IndexError) as exc:
                raise ConfigError(f"{name}: malformed CommonRoad content ({type(exc).__name__}: "
                                  f"{' '.join(str(exc).split())[:120]})") from None
    finally:
        log.setLevel(level)
        log.propagate = propagate
    last = max([int(t.steps[-1]) for t in tracks], default=0)
    if last > MAX_STEPS:
        raise ConfigError(f"{name}: {last} time steps, over the cap of {MAX_STEPS}")
    if len(statics) > MAX_OBSTACLES:
        raise ConfigError(f"{name}: {len(statics)} static obstacles, over the cap of {MAX_OBSTACLES}")
    try:  # a static obstacle is a track that stands still at every step (never a modelled vehicle)
        tracks += tuple(_static(o, last) for o in statics)
    except (AttributeError, TypeError, ValueError) as exc:
        raise ConfigError(f"{name}: malformed static obstacle ({type(exc).__name__})") from None
    for t in tracks:
        if not (np.all(np.isfinite(t.xy)) and np.all(np.isfinite(t.speed))
                and np.all(np.diff(t.steps) == 1)):
            raise ConfigError(f"{name}: obstacle {t.id}: its trajectory must be finite and one state "
                              "per time step")
    if not any(t.is_vehicle for t in tracks):
        raise ConfigError(f"{name}: holds no recorded vehicle (types {sorted(VEHICLE_TYPES)})")
    return RecordedScenario(str(scenario.scenario_id), dt, last + 1, lanelets, tracks, probs, n_inter)
