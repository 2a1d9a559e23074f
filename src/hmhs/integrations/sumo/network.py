"""The shipped SUMO network: routes as paths, path coordinates, conflict zones from the geometry.

Path coordinate
---------------
hmhs models every vehicle on a one-dimensional path (``hmhs.scene``: positions in metres along
each vehicle's own path). Here a path is a SUMO route expanded to its lanes, internal junction
lanes included (:class:`RoutePath`); a vehicle's path position is the start offset of its current
lane plus SUMO's lane position (``vehicle.getLanePosition``), which is the distance of the
vehicle's **front bumper** from the start of the lane. So the path position of hmhs is the front
bumper's, measured from the start of the route's first edge, in SUMO's lane lengths.

Conflict zones (:func:`conflict_zone`)
--------------------------------------
A vehicle of length ``L`` and width ``W`` with its front bumper at path position ``s`` covers
(in SUMO's collision check) a rectangle of width ``W`` between its back at ``s − L`` and its front
at ``s``, following the lane (SUMO's bounding polygon joins the front and the back position).
Every point of that rectangle lies within ``W/2 + c`` of the centre-line arc ``[s − L, s]``, where
``c`` is the largest distance between a chord of length ``L`` and its arc on this path (0 on a
straight lane, ~0.4 m on the left turn; computed, not assumed). Two vehicles can therefore touch
only if some centre-line point ``a`` of one body and ``b`` of the other satisfy
``|a − b| <= r = (W0 + Wi)/2 + c0 + ci``. With ``Near0`` the set of ego path positions of such
points ``a`` (over all ``b`` of the foe path) and ``Near_i`` the foe's, the ego body meets
``Near0`` iff its front ``s`` lies in ``[min Near0, max Near0 + L0]``: that is the ego's zone, and
likewise the foe's. Overlap implies both fronts are in their zones, so the box
``Z0 × Zi`` contains every colliding pair of positions (it over-approximates: the box ignores
which ego part meets which foe part).

The sets are computed on samples spaced ``h`` along both paths: each true centre-line point is
within ``h/2`` of a sample, so sampled pairs are tested with radius ``r + h`` and each zone end is
widened by ``h/2``; the result contains the exact zone (sound), at most ``~2h`` larger.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hmhs.errors import ModelError, StateError, field_error

__all__ = [
    "DATA",
    "NET_FILE",
    "ROUTE_FILE",
    "RoutePath",
    "Zone",
    "conflict_zone",
    "load_paths",
    "route_path",
]

DATA: Path = Path(str(resources.files("hmhs.integrations.sumo") / "data"))
NET_FILE: Path = DATA / "fourway.net.xml"
ROUTE_FILE: Path = DATA / "fourway.rou.xml"


@dataclass(frozen=True)
class RoutePath:
    """One SUMO route as a path: its lanes in driving order, internal junction lanes included.

    Attributes
    ----------
    route_id : str
    lanes : tuple of str
        Lane ids in driving order (e.g. ``SC_0, :C_2_0, CN_0``).
    offsets : ndarray
        Path position (m) of the start of each lane (cumulative SUMO lane lengths).
    lengths : ndarray
        SUMO length of each lane (the unit of ``getLanePosition``).
    shapes : tuple of ndarray
        Each lane's centre-line polyline, shape (k, 2), SUMO's x/y (m).
    junction : tuple of float
        Path positions where the first internal lane starts and the last one ends.
    """

    route_id: str
    lanes: tuple[str, ...]
    offsets: np.ndarray
    lengths: np.ndarray
    shapes: tuple[np.ndarray, ...]
    junction: tuple[float, float]

    @property
    def length(self) -> float:
        """Total path length (m)."""
        return float(self.offsets[-1] + self.lengths[-1])

    def position(self, lane_id: str, lane_position: float) -> float:
        """Path position of a front bumper at ``lane_position`` on ``lane_id``.

        Raises
        ------
        StateError
            ``lane_id`` is not a lane of this route.
        """
        try:
            i = self.lanes.index(lane_id)
        except ValueError:
            raise field_error(
                StateError, "lane_id", f"is not a lane of route {self.route_id!r} {self.lanes}", lane_id
            ) from None
        return float(self.offsets[i] + lane_position)

    def points(self, s: Any) -> np.ndarray:
        """Centre-line points (x, y) at path positions ``s`` (clipped to the path), shape (..., 2).

        Within a lane, SUMO's lane position is mapped to the polyline in proportion to its
        geometric length (SUMO does the same when a lane's length differs from its shape's).
        """
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        out = np.empty(s.shape + (2,))
        idx = np.clip(np.searchsorted(self.offsets, s, side="right") - 1, 0, len(self.lanes) - 1)
        for i, shape in enumerate(self.shapes):
            m = idx == i
            if not np.any(m):
                continue
            seg = np.linalg.norm(np.diff(shape, axis=0), axis=1)
            cum = np.concatenate(([0.0], np.cumsum(seg)))
            u = (s[m] - self.offsets[i]) / self.lengths[i] * cum[-1]
            out[m, 0] = np.interp(u, cum, shape[:, 0])
            out[m, 1] = np.interp(u, cum, shape[:, 1])
        return out


def _read_routes(route_file: Path) -> dict[str, tuple[str, ...]]:
    import xml.etree.ElementTree as ET

    root = ET.parse(route_file).getroot()
    return {r.get("id"): tuple(r.get("edges").split()) for r in root.iter("route")}


def route_path(net: Any, route_id: str, edges: tuple[str, ...],
               lanes: tuple[int, ...] | None = None) -> RoutePath:
    """Expand the edges of one route to its lanes, internal junction lanes included.

    Parameters
    ----------
    net : sumolib.net.Net
        Read with ``withInternal=True``.
    route_id : str
        Names the route in errors.
    edges : tuple of str
        Normal edges in driving order.
    lanes : tuple of int, optional
        The lane index used on each edge; default lane 0 everywhere (single-lane edges).

    Raises
    ------
    ModelError
        An unknown edge, a lane index the edge does not have, or two consecutive lanes without
        a connection.

    Examples
    --------
    >>> import sumolib
    >>> from hmhs.integrations.sumo.network import NET_FILE, route_path
    >>> net = sumolib.net.readNet(str(NET_FILE), withInternal=True)
    >>> route_path(net, "ego", ("SC", "CN")).lanes
    ('SC_0', ':C_2_0', 'CN_0')
    """
    lanes = tuple(lanes) if lanes is not None else (0,) * len(edges)
    if len(lanes) != len(edges) or not edges:
        raise field_error(ModelError, f"route {route_id}.lanes", "must give one lane per edge", lanes)
    seq: list[Any] = []
    for k, eid in enumerate(edges):
        if not net.hasEdge(eid):
            raise field_error(ModelError, f"route {route_id}.edges",
                              "names an edge the network does not have", eid)
        edge = net.getEdge(eid)
        if not 0 <= lanes[k] < edge.getLaneNumber():
            raise field_error(ModelError, f"route {route_id}.edges",
                              f"edge {eid} has no lane {lanes[k]}", edge.getLaneNumber())
        lane = edge.getLane(lanes[k])
        seq.append(lane)
        if k + 1 == len(edges):
            break
        if not net.hasEdge(edges[k + 1]):
            raise field_error(ModelError, f"route {route_id}.edges",
                              "names an edge the network does not have", edges[k + 1])
        nxt_edge = net.getEdge(edges[k + 1])
        if not 0 <= lanes[k + 1] < nxt_edge.getLaneNumber():
            raise field_error(ModelError, f"route {route_id}.edges",
                              f"edge {edges[k + 1]} has no lane {lanes[k + 1]}", nxt_edge.getLaneNumber())
        nxt = nxt_edge.getLane(lanes[k + 1])
        via = [c.getViaLaneID() for c in lane.getOutgoing() if c.getToLane() is nxt]
        if not via:
            raise field_error(
                ModelError, f"route {route_id}.edges", f"{lane.getID()} is not connected to", nxt.getID()
            )
        v = via[0]
        while v:  # follow internal lanes (left turns pass an internal junction)
            internal = net.getLane(v)
            seq.append(internal)
            nxt_via = [c.getViaLaneID() for c in internal.getOutgoing() if c.getToLane() is nxt]
            v = nxt_via[0] if nxt_via else ""
    lengths = np.array([ln.getLength() for ln in seq])
    offsets = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
    internal_idx = [i for i, ln in enumerate(seq) if ln.getID().startswith(":")]
    junction = (
        (float(offsets[internal_idx[0]]), float(offsets[internal_idx[-1]] + lengths[internal_idx[-1]]))
        if internal_idx else (float("nan"), float("nan"))
    )
    return RoutePath(
        route_id=route_id,
        lanes=tuple(ln.getID() for ln in seq),
        offsets=offsets,
        lengths=lengths,
        shapes=tuple(np.asarray(ln.getShape(), dtype=float) for ln in seq),
        junction=junction,
    )


@functools.lru_cache(maxsize=4)
def load_paths(
    net_file: str | Path = NET_FILE, route_file: str | Path = ROUTE_FILE
) -> dict[str, RoutePath]:
    """Read the network (with ``sumolib``) and expand every route of ``route_file`` to a path.

    Single-lane edges only (the shipped scene; :func:`route_path` takes lane indices); the lanes
    between two edges are the internal lanes of their connection, followed through internal
    junctions.

    Raises
    ------
    ModelError
        A route uses a multi-lane edge or two consecutive edges are not connected.
    """
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    paths: dict[str, RoutePath] = {}
    for rid, edges in _read_routes(Path(route_file)).items():
        for eid in edges:
            if net.hasEdge(eid) and net.getEdge(eid).getLaneNumber() != 1:
                raise field_error(ModelError, f"route {rid}.edges", "must use single-lane edges", eid)
        paths[rid] = route_path(net, rid, edges)
    return paths


@dataclass(frozen=True)
class Zone:
    """A conflict zone: the front-bumper intervals of the ego's and the foe's path (m)."""

    ego: tuple[float, float]
    agent: tuple[float, float]
    radius: float
    chord_margin: tuple[float, float]


def _chord_margin(path: RoutePath, length: float, s: np.ndarray, h: float) -> float:
    """Largest distance between the chord [P(s − L), P(s)] and the arc between (plus ``h``)."""
    sub = np.linspace(0.0, 1.0, 21)
    best = 0.0
    for a in s[:: max(1, int(round(0.25 / h)))]:
        arc = path.points(a - length * (1.0 - sub))
        p, q = arc[0], arc[-1]
        d = q - p
        n = float(np.hypot(*d))
        if n == 0.0:
            continue
        dist = np.abs(d[0] * (arc[:, 1] - p[1]) - d[1] * (arc[:, 0] - p[0])) / n
        best = max(best, float(dist.max()))
    return best + (h if best > 0 else 0.0)


def _local_chord_margin(path: RoutePath, length: float, s: np.ndarray, h: float) -> np.ndarray:
    """Per centre-line sample ``a`` of ``s``: the largest chord-to-arc distance of the bodies
    that contain ``a`` (fronts in ``[a, a + length]``, evaluated every 0.25 m and widened by one
    such step), plus ``h`` where positive. A body's points lie within ``W/2`` plus that margin
    of its arc, so the test radius may vary along the path (tighter than one margin for all)."""
    sub = np.linspace(0.0, 1.0, 21)
    fronts = s[:: max(1, int(round(0.25 / h)))]
    dist = np.zeros(fronts.size)
    for k, a in enumerate(fronts):
        arc = path.points(a - length * (1.0 - sub))
        p, q = arc[0], arc[-1]
        d = q - p
        n = float(np.hypot(*d))
        if n > 0.0:
            dist[k] = float((np.abs(d[0] * (arc[:, 1] - p[1]) - d[1] * (arc[:, 0] - p[0])) / n).max())
    lo = np.searchsorted(fronts, s - 0.25, side="left")
    hi = np.searchsorted(fronts, s + length + 0.25, side="right")
    out = np.array([dist[i:j].max() if j > i else 0.0 for i, j in zip(lo, hi, strict=True)])
    return np.where(out > 0.0, out + h, 0.0)


def conflict_zone(
    ego: RoutePath,
    foe: RoutePath,
    ego_size: tuple[float, float],
    foe_size: tuple[float, float],
    *,
    step: float = 0.05,
    reach: float = 30.0,
    join_length: float = 30.0,
    local_margin: bool = False,
) -> Zone | None:
    """Conflict zone of two paths for vehicles of sizes ``(length, width)`` (module docstring).

    Parameters
    ----------
    ego, foe : RoutePath
    ego_size, foe_size : (float, float)
        Length and width (m) of each vehicle.
    step : float
        Sample spacing ``h`` along both paths (m); the zone is sound for every ``h`` and tight to
        about ``2h``.
    reach : float
        Only path positions within ``reach`` metres of each path's junction part are sampled
        (centre lines farther away are more than ``r`` apart; checked: a zone end that touches a
        range end cut by ``reach`` is a ``ModelError``; one that touches the path's own start or
        end is that end, exactly).
    join_length : float
        Paths that join (a merge: from some lane on they share the lanes) are sampled up to
        ``join_length`` metres past the start of their first shared lane: the merge zone. Past
        it the two vehicles follow each other on one lane, which is car following, not a
        crossing conflict (not covered by the zone).
    local_margin : bool
        Use the chord margin of the bodies around each sample (:func:`_local_chord_margin`)
        instead of the path's largest for every sample: tighter where a turn is far (a path
        beside the other's straight lane), equally sound. The shipped junction's zones use the
        path's largest.

    Returns
    -------
    Zone or None
        None if the two bodies can never touch.

    Examples
    --------
    >>> from hmhs.integrations.sumo.network import conflict_zone, load_paths
    >>> p = load_paths()
    >>> conflict_zone(p["ego"], p["cross_we"], (5.0, 1.8), (5.0, 1.8)).ego
    (196.525, 205.226)
    """
    if not step > 0:
        raise field_error(ModelError, "step", "must be > 0", step)
    (l0, w0), (l1, w1) = ego_size, foe_size
    lo0, hi0 = max(0.0, ego.junction[0] - reach), min(ego.length, ego.junction[1] + reach)
    lo1, hi1 = max(0.0, foe.junction[0] - reach), min(foe.length, foe.junction[1] + reach)
    # which range ends are the path's own (a zone may touch them) rather than cut by reach
    own0 = [lo0 == 0.0, hi0 == ego.length]
    own1 = [lo1 == 0.0, hi1 == foe.length]
    shared = [ln for ln in foe.lanes if ln in ego.lanes]
    if shared:  # a merge: sample up to join_length past the first shared lane's start
        j_e = float(ego.offsets[ego.lanes.index(shared[0])])
        j_f = float(foe.offsets[foe.lanes.index(shared[0])])
        hi0, own0[1] = min(ego.length, j_e + join_length), True
        hi1, own1[1] = min(foe.length, j_f + join_length), True
    s0 = np.arange(lo0, hi0, step)
    s1 = np.arange(lo1, hi1, step)
    if s0.size == 0 or s1.size == 0:
        return None
    if local_margin:
        m0, m1 = _local_chord_margin(ego, l0, s0, step), _local_chord_margin(foe, l1, s1, step)
        c0, c1 = float(m0.max()), float(m1.max())
    else:
        c0 = _chord_margin(ego, l0, s0, step)
        c1 = _chord_margin(foe, l1, s1, step)
    r = 0.5 * (w0 + w1) + c0 + c1
    p0, p1 = ego.points(s0), foe.points(s1)
    near0 = np.zeros(s0.size, dtype=bool)
    near1 = np.zeros(s1.size, dtype=bool)
    thr = (r + step) ** 2
    for a in range(0, s0.size, 512):  # in blocks: long paths would not fit one distance matrix
        if local_margin:
            thr = (0.5 * (w0 + w1) + m0[a : a + 512, None] + m1[None, :] + step) ** 2
        nb = ((p0[a : a + 512, None, :] - p1[None, :, :]) ** 2).sum(axis=-1) <= thr
        near0[a : a + 512] = nb.any(axis=1)
        near1 |= nb.any(axis=0)
    n0, n1 = np.flatnonzero(near0), np.flatnonzero(near1)
    if n0.size == 0:
        return None
    h2 = 0.5 * step
    ends = []
    for name, n, s, (lo, hi), own in (("ego", n0, s0, (lo0, hi0), own0), ("foe", n1, s1, (lo1, hi1), own1)):
        start, stop = s[n[0]] - h2, s[n[-1]] + h2
        if n[0] == 0:
            if not own[0]:
                raise field_error(
                    ModelError, "reach", f"too small: the {name} zone touches the sampled range", reach
                )
            start = lo
        if n[-1] == s.size - 1:
            if not own[1]:
                raise field_error(
                    ModelError, "reach", f"too small: the {name} zone touches the sampled range", reach
                )
            stop = hi
        ends.append((start, stop))

    def outward(lo: float, hi: float) -> tuple[float, float]:  # to the mm, never inward
        return (math.floor(lo * 1e3) / 1e3, math.ceil(hi * 1e3) / 1e3)

    return Zone(
        ego=outward(ends[0][0], ends[0][1] + l0),
        agent=outward(ends[1][0], ends[1][1] + l1),
        radius=float(r),
        chord_margin=(c0, c1),
    )
