"""hmhs's model of a recorded scenario: paths, conflict zones, hidden-mode agents, scenes.

Paths
    A vehicle's path is the polyline of its recorded centre positions (samples closer than
    :data:`MIN_SPACING` to the previous kept one are dropped, so a standing car adds no length),
    parametrised by arc length; its heading along the path is its recorded orientation,
    interpolated in arc length. The path coordinate of a recorded sample is the arc length at
    that sample (nondecreasing). *Assumption (route known):* for every recorded vehicle the
    supervisor knows the geometry of the path it will drive (as from a route announced over V2X,
    or from the lanelet it is on where the map leaves one choice), never its timing: the
    supervisor reads positions, speeds and headings only at the current step.
Zones
    For the controlled vehicle e and a recorded vehicle a, the set of path coordinates
    ``(s_e, s_a)`` at which the two true rectangles intersect is scanned on a grid of
    :data:`ZONE_STEP` (:func:`hmhs.geometry.overlap_grid`, the code that derives the four-way
    scene's zones). Each connected piece of that set is one conflict zone: where the two paths
    cross (headings more than :data:`ALIGNED_DEG` apart) its whole bounding box; where they run
    along each other (a merge, a lane change, the same lane) only its entry, the part within
    ``L_e + L_a`` of the first contact on both paths: who enters a shared stretch first is
    decided there, and beyond it the contact is car following (the controlled vehicle's desired
    input keeps a gap to a leader; a replayed follower cannot react: its own collision class).
    A shared piece that is in contact where one of the two records begins (the two cars are
    in the same lane when the recording starts) has no entry to decide: it is car following
    only, no zone.
    Each box is widened by one grid step (:func:`hmhs.geometry.zone_box`).
Agents
    Every recorded vehicle with a zone is an :class:`hmhs.scene.Agent` with the paper's chain
    of hidden modes a -> c -> b, the estimator of Sec. VIII and its moving-average events, an
    acceleration envelope for the model monitor, and the bands of a :class:`Bands`
    (the paper's or fitted from the recording, :mod:`hmhs.integrations.commonroad.bands`).

Examples
--------
>>> import numpy as np
>>> from hmhs.integrations.commonroad.model import TrackPath
>>> p = TrackPath.from_samples(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [3.0, 0.0]]),
...                            np.zeros(4))
>>> p.length, p.coords.tolist()
(3.0, [0.0, 1.0, 1.0, 3.0])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.errors import ModelError, field_error
from hmhs.geometry import overlap_grid, zone_box

__all__ = ["ALIGNED_DEG", "Bands", "PAPER_BANDS", "TrackPath", "Zone", "agent_for", "derive_zones",
           "pair_zones", "scene_for"]

#: Samples closer than this (m) to the previous kept one are dropped from a path.
MIN_SPACING: float = 0.3
#: Grid step (m) of the zone derivation.
ZONE_STEP: float = 0.4
#: Paths whose headings differ by less than this (degrees) at a contact run along each other.
ALIGNED_DEG: float = 30.0
#: Bound (m) of the error of a recorded vehicle's path coordinate as the supervisor reads it: the
#: coordinate is quantised by MIN_SPACING (a standing car's jitter below it is dropped, above it
#: moves the coordinate), and after the first samples the arc length and the integral of the
#: recorded speed differ by at most 0.11 m per step in the three recordings measured
#: (``replay.SETTLE``): 0.3 + 0.11, rounded up. The speeds are read as recorded (ē_v = 0).
POSITION_ERROR: float = 0.45
#: The controlled vehicle's input range (m/s²): braking, accelerating.
EGO_U: tuple[float, float] = (-4.0, 2.0)


@dataclass(frozen=True)
class Bands:
    """The hidden modes of a recorded driver: ``beta`` of a, c, b (m/s²), ``d_bar``, the
    detection window (s) and the moving-average thresholds of ``y_cb`` and ``y_b``, the
    envelope (m/s²) the monitor falls back on, and the speed cap ``vmax`` (m/s)."""

    beta: tuple[float, float, float]
    d_bar: float
    window: float
    thresholds: tuple[float, float]
    envelope: tuple[float, float] = (-9.0, 6.0)
    name: str = "paper"

    def bands(self) -> dict[str, tuple[float, float]]:
        """Each mode's acceleration band ``[β − d̄, β + d̄]``."""
        return {q: (b - self.d_bar, b + self.d_bar) for q, b in zip("acb", self.beta, strict=True)}


#: The paper's bands (Sec. VIII): β = 0.6, 0, −0.6 m/s², d̄ = 0.4, T = 1 s, thresholds 0, −0.4.
PAPER_BANDS = Bands((0.6, 0.0, -0.6), 0.4, 1.0, (0.0, -0.4), name="paper")


class TrackPath:
    """A path through recorded samples (module docstring): ``points`` (M, 2), arc length
    ``s`` (M,), heading (M,) at the points; ``coords`` (K,): the coordinate of every sample."""

    def __init__(self, points: np.ndarray, s: np.ndarray, heading: np.ndarray, coords: np.ndarray):
        self.points, self.s, self.heading, self.coords = points, s, heading, coords

    @classmethod
    def from_samples(cls, xy: np.ndarray, heading: np.ndarray) -> TrackPath:
        xy = np.asarray(xy, dtype=float)
        heading = np.unwrap(np.asarray(heading, dtype=float))
        keep = [0]
        for k in range(1, len(xy)):
            if np.linalg.norm(xy[k] - xy[keep[-1]]) >= MIN_SPACING:
                keep.append(k)
        if keep[-1] != len(xy) - 1 and np.linalg.norm(xy[-1] - xy[keep[-1]]) > 1e-9:
            keep.append(len(xy) - 1)
        pts = xy[keep]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        # every sample's coordinate: that of the last kept point plus its distance from it
        idx = np.searchsorted(np.array(keep), np.arange(len(xy)), side="right") - 1
        coords = s[idx] + np.linalg.norm(xy - pts[idx], axis=1) * (np.arange(len(xy)) != np.array(keep)[idx])
        coords = np.minimum(np.maximum.accumulate(coords), s[-1])
        return cls(pts, s, heading[keep], coords)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose(self, s: Any) -> tuple[np.ndarray, np.ndarray]:
        """Centre(s) ``(..., 2)`` and heading(s) at coordinate(s) ``s`` (clamped to the path)."""
        s = np.asarray(s, dtype=float)
        if len(self.s) == 1:
            return np.broadcast_to(self.points[0], s.shape + (2,)).copy(), np.full(s.shape, self.heading[0])
        x = np.interp(s, self.s, self.points[:, 0])
        y = np.interp(s, self.s, self.points[:, 1])
        return np.stack([x, y], axis=-1), np.interp(s, self.s, self.heading)


@dataclass(frozen=True)
class Zone:
    """One derived conflict zone: ``ego`` and ``agent`` intervals (m) and its ``kind``:
    ``"crossing"`` or ``"shared"`` (the entry of a stretch both paths share)."""

    ego: tuple[float, float]
    agent: tuple[float, float]
    kind: str


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def derive_zones(path_e: TrackPath, size_e: tuple[float, float], path_a: TrackPath,
                 size_a: tuple[float, float], step: float = ZONE_STEP) -> tuple[Zone, ...]:
    """Every conflict zone of the pair (module docstring); ``size_* = (length, width)``, the
    reference point is the centre. Empty when the rectangles never meet along the paths."""
    from scipy import ndimage

    if path_e.length < step or path_a.length < step:
        return ()
    s_e = np.arange(0.0, path_e.length + step, step)
    s_a = np.arange(0.0, path_a.length + step, step)
    (le, we), (la, wa) = size_e, size_a
    hit = overlap_grid(path_e.pose, path_a.pose, s_e, s_a, (le, we, le / 2), (la, wa, la / 2))
    if not hit.any():
        return ()
    labels, n = ndimage.label(hit, structure=np.ones((3, 3)))
    _, he = path_e.pose(s_e)
    _, ha = path_a.pose(s_a)
    zones = []
    ie_all, ia_all = np.nonzero(labels)
    lab = labels[ie_all, ia_all]
    for c in range(1, n + 1):
        ie, ia = ie_all[lab == c], ia_all[lab == c]
        part = np.zeros_like(hit)
        diff = np.degrees(np.abs(_wrap(he[ie] - ha[ia])))
        if np.median(diff) < ALIGNED_DEG:
            first_e, first_a = s_e[ie].min(), s_a[ia].min()
            if min(first_e, first_a) <= step:
                # in contact where one of the two records begins: the same lane from the start,
                # car following (no order to decide at an entry)
                continue
            reach = le + la
            sel = (s_e[ie] <= first_e + reach) & (s_a[ia] <= first_a + reach)
            part[ie[sel], ia[sel]] = True
            kind = "shared"
        else:
            part[ie, ia] = True
            kind = "crossing"
        ego, agent = zone_box(part, s_e, s_a, step)
        zones.append(Zone(ego, agent, kind))
    return tuple(sorted(zones, key=lambda z: z.ego[0]))


def pair_zones(recording: Any, paths: dict[int, TrackPath]) -> dict[tuple[int, int], tuple[Zone, ...]]:
    """Zones of every ordered pair of vehicles ``(e, a)`` of ``recording``
    (:class:`~hmhs.integrations.commonroad.reader.RecordedScenario`) that are recorded at the
    same time and whose paths come within reach of each other (pairs without a zone are left
    out). ``paths``: vehicle id -> its :class:`TrackPath`."""
    vehicles = [t for t in recording.vehicles if paths[t.id].length >= ZONE_STEP]
    boxes = {}
    for t in vehicles:
        r = 0.5 * math.hypot(t.length, t.width)
        p = paths[t.id].points
        boxes[t.id] = (p.min(0) - r, p.max(0) + r)
    out: dict[tuple[int, int], tuple[Zone, ...]] = {}
    for i, e in enumerate(vehicles):
        for a in vehicles[i + 1:]:
            if a.first > e.last or e.first > a.last:
                continue
            (lo1, hi1), (lo2, hi2) = boxes[e.id], boxes[a.id]
            if np.any(hi1 < lo2) or np.any(hi2 < lo1):
                continue
            zs = derive_zones(paths[e.id], (e.length, e.width), paths[a.id], (a.length, a.width))
            if zs:
                out[(e.id, a.id)] = zs
                out[(a.id, e.id)] = tuple(sorted((Zone(z.agent, z.ego, z.kind) for z in zs),
                                                 key=lambda z: z.ego[0]))
    return out


def agent_for(name: str, zones: tuple[Zone, ...], bands: Bands, vmax: float) -> Any:
    """The :class:`hmhs.scene.Agent` of one recorded vehicle (module docstring)."""
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection

    a, c, b = frozenset("acb"), frozenset("cb"), frozenset("b")
    est = EstimatorSpec((a, c, b), ("y_cb", "y_b"),
                        {(a, "y_cb"): c, (a, "y_b"): b, (c, "y_b"): b})
    modes = tuple(Mode(q, v) for q, v in zip("acb", bands.beta, strict=True))
    return Agent(name, LongitudinalDynamics(0.0, vmax), modes,
                 bands.d_bar, tuple(ConflictZone(ego=z.ego, agent=z.agent) for z in zones),
                 transitions={("a", "sigma"): "c", ("c", "sigma"): "b"}, estimator=est,
                 detection=MovingAverageDetection({"y_cb": bands.thresholds[0], "y_b": bands.thresholds[1]}),
                 envelope=bands.envelope)


def scene_for(names: list[str], zones: list[tuple[Zone, ...]], bands: Bands, vmax_ego: float,
              vmax_agents: float, dt: float, monitor: bool = True, detect: bool | list[bool] = True,
              distrusted: list[bool] | None = None) -> Any:
    """The :class:`hmhs.scene.Scene` of one controlled vehicle and these agents (one per name);
    ``detect=False``: no detection events, every estimate stays all modes (mode-unaware: sound
    for drivers who return along the chain, b -> a, which the chain's estimator is not); a list:
    per agent. ``distrusted`` (per agent): the monitor flagged it before this scene was built; its
    modes are replaced by the envelope (every mode's band is the envelope), so that a rebuilt
    scene keeps bounding it by the envelope as the flag did."""
    import dataclasses

    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.scene import Scene

    if not names:
        raise field_error(ModelError, "agents", "must hold at least one agent with a zone")
    agents = [agent_for(n, z, bands, vmax_agents) for n, z in zip(names, zones, strict=True)]
    if not monitor:
        agents = [dataclasses.replace(a, envelope=None) for a in agents]
    flags = [detect] * len(agents) if isinstance(detect, bool) else list(detect)
    agents = [a if on else dataclasses.replace(a, detection=None)
              for a, on in zip(agents, flags, strict=True)]
    if distrusted is not None:
        from hmhs.scene import Mode

        lo, hi = bands.envelope
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        agents = [dataclasses.replace(a, modes=tuple(Mode(m.name, mid) for m in a.modes), d_bar=half,
                                      detection=None) if off else a
                  for a, off in zip(agents, distrusted, strict=True)]
    from hmhs.measurement import MeasurementModel

    errors = (0.0,) + (POSITION_ERROR,) * len(agents)  # the ego knows its own state
    measurement = MeasurementModel(position_error=errors) if monitor else None
    return Scene(LongitudinalDynamics(0.0, vmax_ego), EGO_U, tuple(agents), dt=dt, window=bands.window,
                 name="commonroad take-over", measurement=measurement)
