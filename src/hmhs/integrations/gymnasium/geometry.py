"""Paths along highway-env lanes and conflict zones between two paths.

A *path* is the sequence of lanes a vehicle follows (its route). Its coordinate is the arc length
``s`` of the lane centre lines, lane after lane. A *conflict zone* between the controlled vehicle's
path and an agent's path is a box ``[elo, ehi] x [alo, ahi]`` of (ego arc length, agent arc length)
pairs; Bad (Def. 2, Sec. VIII of the paper, one box per zone) is their union. The boxes cover every
pair of centre positions at which the two footprints can overlap:

* footprint: the vehicle's rectangle (``LENGTH x WIDTH``) at the centre line, widened to the
  lane-frame extent of the real body (lateral offset, and the heading error of highway-env's
  bicycle model, whose body turns against the direction of motion in curves): see
  :class:`ZoneMargins`;
* sampling: both paths are sampled every ``ds``; each footprint is further widened by
  ``ds/2 (1 + r/R_min)`` (``r`` its half diagonal, ``R_min`` the smallest lane radius), which is
  how far any point of it moves when the centre moves by ``ds/2`` along the path, so every
  overlapping pair has an overlapping sampled neighbour within ``ds/2`` in each coordinate;
* highway-env flags a crash one simulation substep early when the footprints, moved by their
  velocity over the substep, would overlap (``will_intersect``): each zone is extended backwards by
  ``sweep_ego`` (ego) and ``sweep_agent`` (agent) metres (the distance one substep covers at the
  top speed) so the flag implies the pair is in the zone one substep later.

The ego path is cut into bins of ``bin_size`` metres; for each bin the box holds the hull of the
agent coordinates overlapping any ego sample in the bin (widened by ``ds/2`` on every side). A
crossing gives a few boxes, a shared stretch (same lane ahead, merge) a staircase along the
diagonal, which is how a car-following conflict appears in this representation.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from hmhs.errors import ModelError, field_error


def _lane_radius(lane: object) -> float:
    return float(getattr(lane, "radius", np.inf))


@dataclass(frozen=True)
class Path:
    """A vehicle's path: highway-env lanes end to end, coordinate = arc length ``s`` [m].

    Parameters
    ----------
    lane_ids : tuple
        Lane indices ``(from, to, id)`` in driving order.
    lanes : tuple
        The lane objects (``road.network.get_lane(index)``).
    """

    lane_ids: tuple
    lanes: tuple = field(compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.lanes or len(self.lanes) != len(self.lane_ids):
            raise field_error(
                ModelError, "path.lanes", "must be a non-empty list matching lane_ids", len(self.lanes)
            )
        lengths = np.array([float(lane.length) for lane in self.lanes])
        object.__setattr__(self, "_starts", np.concatenate(([0.0], np.cumsum(lengths)[:-1])))
        object.__setattr__(self, "_lengths", lengths)
        # the same values as Python floats, for the one-point queries of the shield's every step
        object.__setattr__(self, "_starts_list", [float(x) for x in self._starts])

    @classmethod
    def from_route(cls, network: object, route: list) -> Path:
        """The path of a route ``[(from, to, id or None), ...]`` (``None`` → lane 0)."""
        ids = tuple((a, b, 0 if i is None else int(i)) for a, b, i in route)
        return cls(ids, tuple(network.get_lane(index) for index in ids))

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self._starts[-1] + self._lengths[-1])

    @property
    def min_radius(self) -> float:
        """Smallest lane radius on the path (``inf`` when all lanes are straight)."""
        return min(_lane_radius(lane) for lane in self.lanes)

    @cached_property
    def curves(self) -> tuple[tuple[float, float, int], ...]:
        """``(start, end, turn)`` of each circular lane; ``turn = +1`` for a left turn, ``-1`` right.

        Computed once per path (the lanes do not change).
        """
        out = []
        for j, lane in enumerate(self.lanes):
            if np.isfinite(_lane_radius(lane)):
                dh = (lane.heading_at(self._lengths[j]) - lane.heading_at(0.0) + np.pi) % (2 * np.pi) - np.pi
                out.append(
                    (float(self._starts[j]), float(self._starts[j] + self._lengths[j]), 1 if dh > 0 else -1)
                )
        return tuple(out)

    def lane_of(self, s: np.ndarray) -> np.ndarray:
        """Index of the lane that arc lengths ``s`` lie on."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        return np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.lanes) - 1)

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre-line points, lane headings and lane radii at arc lengths ``s`` (clipped to the path)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        k = self.lane_of(s)
        xy = np.empty((s.size, 2))
        heading = np.empty(s.size)
        radius = np.empty(s.size)
        for j, lane in enumerate(self.lanes):
            m = k == j
            if not m.any():
                continue
            local = s[m] - self._starts[j]
            xy[m] = [lane.position(x, 0.0) for x in local]
            heading[m] = [lane.heading_at(x) for x in local]
            radius[m] = _lane_radius(lane)
        return xy, heading, radius

    def offset_left(self, position: np.ndarray, s: float) -> tuple[float, float]:
        """Offset of ``position`` to the left of the centre line at ``s``, and the lane heading there.

        One point: the arithmetic of :meth:`sample` on scalars (clip, lane, local coordinate),
        without its arrays.
        """
        s = min(max(float(s), 0.0), self.length)
        j = min(max(bisect_right(self._starts_list, s) - 1, 0), len(self.lanes) - 1)
        lane = self.lanes[j]
        local = s - self._starts[j]
        xy = np.asarray(lane.position(local, 0.0), dtype=float)
        heading = float(lane.heading_at(local))
        n = np.array([-np.sin(heading), np.cos(heading)])
        return float(np.dot(np.asarray(position, dtype=float) - xy, n)), heading

    def locate(self, position: np.ndarray, hint: int = 0) -> tuple[float, float, int]:
        """Arc length, lateral offset and lane number of a world position.

        The position is projected on each lane from ``hint`` on; the lane with the smallest lateral
        offset among those whose longitudinal range contains the projection wins (progress along a
        route never goes back to an earlier lane). Before the first lane or past the last one the
        arc length extends the end lane.
        """
        best = None
        for j in range(max(0, hint), len(self.lanes)):
            lon, lat = self.lanes[j].local_coordinates(np.asarray(position, dtype=float))
            inside = -1e-6 <= lon <= self._lengths[j] + 1e-6
            key = (not inside, abs(lat))
            if best is None or key < best[0]:
                best = (key, j, float(lon), float(lat))
        _, j, lon, lat = best
        if 0 < j < len(self.lanes) - 1 or (j == 0 and lon > 0) or (j == len(self.lanes) - 1 and lon < 0):
            lon = min(max(lon, 0.0), self._lengths[j])
        return float(self._starts[j] + lon), lat, j


def _steps(table: tuple, d: np.ndarray) -> np.ndarray:
    """Step profile: ``table = ((d1, e1), (d2, e2), ...)``: ``e_k`` for ``d`` in ``[d_{k-1}, d_k)``."""
    out = np.full(d.shape, np.nan)
    lo = 0.0
    for hi, e in table:
        out = np.where(np.isnan(out) & (d >= lo) & (d < hi), e, out)
        lo = hi
    return out


def _step_at(table: tuple, d: float) -> float | None:
    """:func:`_steps` at one distance (``None`` where it gives NaN)."""
    lo = 0.0
    for hi, e in table:
        if lo <= d < hi:
            return float(e)
        lo = hi
    return None


@dataclass(frozen=True)
class ZoneMargins:
    """Geometric allowances of the conflict zones (metres); see the module docstring.

    A footprint is the vehicle's rectangle at the centre line, widened on each side to the
    lane-frame extent of the real body: with lateral offset ``lat`` (to the left) and heading
    error ``theta``, the body reaches ``lat + e`` to the left and ``-lat + e`` to the right of
    the centre line, ``e = L/2 |sin theta| + W/2 |cos theta|``; the allowance is that minus
    ``W/2``. It is a step profile of the distance to the nearest circular lane, separately for the
    *inner* side of that turn and the *outer* one (highway-env's bicycle model turns its body
    against the direction of motion in a curve, its steering controller looks ahead before and
    converges after it): ``*_inside`` (distance from the start of the curve), ``*_after`` (from
    its end), ``*_before`` (to its start); ``ext_far`` elsewhere. The defaults are what
    :func:`hmhs.integrations.gymnasium.calibration.record` measured on intersection-v0 (see
    docs/gymnasium.md) rounded up by max(0.1 m, 15 %); the shield's monitor checks every modelled
    vehicle against them at every step.

    Parameters
    ----------
    inner_inside, inner_after, inner_before, outer_inside, outer_after, outer_before : tuple
        Step profiles ``((d1, e1), (d2, e2), ...)``: allowance ``e_k`` for a distance in
        ``[d_{k-1}, d_k)`` [m]; past the last step ``ext_far``.
    ext_far : float
        Lateral allowance away from curves [m].
    ext_long : float
        Longitudinal allowance [m].
    sweep_ego, sweep_agent : float
        Backward extension of the zones for highway-env's one-substep-ahead crash flag [m].
    ds : float
        Sampling step along both paths [m].
    bin_size : float
        Length of an ego bin (the width of one box along the ego path) [m].
    """

    inner_inside: tuple = ((2.0, 0.5), (4.0, 0.8), (8.0, 1.2), (16.0, 1.6), (np.inf, 1.15))
    inner_after: tuple = (
        (2.0, 1.6),
        (4.0, 1.1),
        (8.0, 0.8),
        (12.0, 0.45),
        (16.0, 0.25),
        (20.0, 0.15),
        (30.0, 0.1),
    )
    inner_before: tuple = ((3.0, 0.45),)
    outer_inside: tuple = ((2.0, 0.35), (4.0, 0.55), (8.0, 0.65), (np.inf, 0.85))
    outer_after: tuple = ((2.0, 0.45), (4.0, 0.35), (8.0, 0.15))
    outer_before: tuple = ((3.0, 0.35),)
    ext_far: float = 0.1
    ext_long: float = 0.3
    sweep_ego: float = 0.7
    sweep_agent: float = 0.7
    ds: float = 0.25
    bin_size: float = 1.0

    PROFILES = ("inner_inside", "inner_after", "inner_before", "outer_inside", "outer_after", "outer_before")

    def __post_init__(self) -> None:
        for name in ("ext_far", "ext_long", "sweep_ego", "sweep_agent"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise field_error(ModelError, f"margins.{name}", "must be finite and >= 0", value)
        for name in ("ds", "bin_size"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise field_error(ModelError, f"margins.{name}", "must be finite and > 0", value)
        for name in self.PROFILES:
            table = getattr(self, name)
            try:
                d = np.array([float(x) for x, _ in table])
                e = np.array([float(y) for _, y in table])
            except (TypeError, ValueError):
                raise field_error(
                    ModelError, f"margins.{name}", "must be pairs (distance, allowance)", table
                ) from None
            if (
                d.size == 0
                or np.any(np.diff(d) <= 0)
                or d[0] <= 0
                or np.any(~np.isfinite(e))
                or np.any(e < 0)
            ):
                raise field_error(
                    ModelError,
                    f"margins.{name}",
                    "must have increasing distances > 0 and finite allowances >= 0",
                    table,
                )

    @property
    def widest(self) -> float:
        return max([self.ext_far] + [e for name in self.PROFILES for _, e in getattr(self, name)])

    def ext_lat_at(self, path: Path, s: float) -> tuple[float, float]:
        """:meth:`ext_lat` at one arc length, in scalar arithmetic (the same comparisons and maxima).

        Examples
        --------
        >>> class L:  # minimal straight lane
        ...     length = 10.0
        ...     def heading_at(self, s): return 0.0
        >>> ZoneMargins().ext_lat_at(Path((("a", "b", 0),), (L(),)), 3.0)
        (0.1, 0.1)
        """
        s = float(s)
        left = right = float(self.ext_far)
        for start, end, turn in path.curves:
            for side in ("inner", "outer"):
                if start <= s <= end:
                    e = _step_at(getattr(self, side + "_inside"), s - start)
                elif s > end:
                    e = _step_at(getattr(self, side + "_after"), s - end)
                elif s < start:
                    e = _step_at(getattr(self, side + "_before"), start - s)
                else:  # s is NaN
                    e = None
                if e is None:
                    continue
                if (side == "inner") == (turn > 0):
                    left = max(left, e)
                else:
                    right = max(right, e)
        return left, right

    def ext_lat(self, path: Path, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Allowances ``(left, right)`` of the footprint at arc lengths ``s`` of ``path``."""
        s = np.asarray(s, dtype=float)
        left = np.full(s.shape, self.ext_far)
        right = np.full(s.shape, self.ext_far)
        for start, end, turn in path.curves:
            for side in ("inner", "outer"):
                parts = (
                    np.where(
                        (s >= start) & (s <= end), _steps(getattr(self, side + "_inside"), s - start), np.nan
                    ),
                    np.where(s > end, _steps(getattr(self, side + "_after"), s - end), np.nan),
                    np.where(s < start, _steps(getattr(self, side + "_before"), start - s), np.nan),
                )
                # a left turn (turn = +1) has its inner side on the left
                to_left = (side == "inner") == (turn > 0)
                for e in parts:
                    if to_left:
                        left = np.where(np.isnan(e), left, np.maximum(left, e))
                    else:
                        right = np.where(np.isnan(e), right, np.maximum(right, e))
        return left, right


def footprint_extent(
    lat_left: np.ndarray, heading_error: np.ndarray, length: float = 5.0, width: float = 2.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Excess ``(left, right, long)`` of a body's lane-frame extent over the nominal rectangle.

    ``lat_left`` is the centre's offset to the left of the lane centre line, ``heading_error`` the
    body heading minus the lane heading.
    """
    th = np.abs(np.asarray(heading_error, dtype=float))
    e = length / 2 * np.sin(th) + width / 2 * np.cos(th)
    lat_left = np.asarray(lat_left, dtype=float)
    ext_long = length / 2 * np.cos(th) + width / 2 * np.sin(th) - length / 2
    return lat_left + e - width / 2, -lat_left + e - width / 2, ext_long


def _overlap(c1, h1, l1, w1, c2, h2, l2, w2) -> np.ndarray:
    """Separating-axis test of oriented rectangles (centres, headings, half dims), vectorised."""
    u1 = np.stack([np.cos(h1), np.sin(h1)], -1)
    n1 = np.stack([-np.sin(h1), np.cos(h1)], -1)
    u2 = np.stack([np.cos(h2), np.sin(h2)], -1)
    n2 = np.stack([-np.sin(h2), np.cos(h2)], -1)
    d = c2 - c1
    ok = np.ones(d.shape[:-1], dtype=bool)
    for axis in (u1, n1, u2, n2):
        dist = np.abs(np.sum(d * axis, -1))
        r1 = l1 * np.abs(np.sum(u1 * axis, -1)) + w1 * np.abs(np.sum(n1 * axis, -1))
        r2 = l2 * np.abs(np.sum(u2 * axis, -1)) + w2 * np.abs(np.sum(n2 * axis, -1))
        ok &= dist <= r1 + r2
    return ok


def conflict_boxes(
    ego: Path,
    agent: Path,
    margins: ZoneMargins,
    *,
    ego_dims: tuple[float, float] = (5.0, 2.0),
    agent_dims: tuple[float, float] = (5.0, 2.0),
) -> np.ndarray:
    """Conflict zones between two paths, as an array of boxes ``(elo, ehi, alo, ahi)`` [m].

    Parameters
    ----------
    ego, agent : Path
        The controlled vehicle's and the agent's paths.
    margins : ZoneMargins
        Geometric allowances (module docstring).
    ego_dims, agent_dims : (float, float)
        ``(LENGTH, WIDTH)`` of each vehicle.

    Returns
    -------
    numpy.ndarray
        Shape ``(B, 5)``: ``elo, ehi, alo, ahi, shared``; ``shared = 1`` when every overlapping
        pair of the box lies on one lane of both paths (a car-following conflict on a shared
        stretch), 0 for a crossing or merge. Empty ``(0, 5)`` when the footprints never overlap.

    Examples
    --------
    Two straight perpendicular paths crossing at the origin give one group of boxes around it:

    >>> class L:  # minimal straight lane
    ...     def __init__(self, a, b): self.a, self.b = np.array(a, float), np.array(b, float)
    ...     length = property(lambda self: float(np.linalg.norm(self.b - self.a)))
    ...     def position(self, s, lat): return self.a + (self.b - self.a) / self.length * s
    ...     def heading_at(self, s): return float(np.arctan2(*(self.b - self.a)[::-1]))
    >>> p = Path((("a", "b", 0),), (L((-20, 0), (20, 0)),))
    >>> q = Path((("c", "d", 0),), (L((0, -20), (0, 20)),))
    >>> boxes = conflict_boxes(p, q, ZoneMargins(ext_far=0, ext_long=0, sweep_ego=0, sweep_agent=0))
    >>> bool(boxes[:, 0].min() < 20 - 2.5 < boxes[:, 1].max())
    True
    """
    m = margins
    se = np.arange(0.0, ego.length + m.ds / 2, m.ds)
    sa = np.arange(0.0, agent.length + m.ds / 2, m.ds)
    xe, he, _ = ego.sample(se)
    xa, ha, _ = agent.sample(sa)
    r_min = min(ego.min_radius, agent.min_radius)
    diag = 0.5 * np.hypot(max(ego_dims[0], agent_dims[0]), max(ego_dims[1], agent_dims[1])) + m.widest
    grow = m.ds / 2 * (1.0 + (diag / r_min if np.isfinite(r_min) else 0.0))

    def rect(path, s, x, h, dims):
        left, right = m.ext_lat(path, s)
        n = np.stack([-np.sin(h), np.cos(h)], -1)
        centre = x + n * ((left - right) / 2)[:, None]  # shift towards the wider side
        return (
            centre,
            np.full(s.size, dims[0] / 2 + m.ext_long + grow),
            dims[1] / 2 + (left + right) / 2 + grow,
        )

    xe, le, we = rect(ego, se, xe, he, ego_dims)
    xa, la, wa = rect(agent, sa, xa, ha, agent_dims)
    reach = np.hypot(le.max(), we.max()) + np.hypot(la.max(), wa.max())
    hit = np.zeros((se.size, sa.size), dtype=bool)
    chunk = max(1, 200_000 // max(sa.size, 1))
    for i0 in range(0, se.size, chunk):
        i1 = min(se.size, i0 + chunk)
        d = np.linalg.norm(xe[i0:i1, None, :] - xa[None, :, :], axis=-1)
        near = d <= reach
        if not near.any():
            continue
        ii, jj = np.nonzero(near)
        ii = ii + i0
        hit[ii, jj] = _overlap(xe[ii], he[ii], le[ii], we[ii], xa[jj], ha[jj], la[jj], wa[jj])
    if not hit.any():
        return np.zeros((0, 5))
    lane_e = ego.lane_of(se)
    lane_a = agent.lane_of(sa)
    ids_e = np.array([hash(ego.lane_ids[j]) for j in lane_e])
    ids_a = np.array([hash(agent.lane_ids[j]) for j in lane_a])
    rows = np.nonzero(hit.any(axis=1))[0]
    bins = np.floor(se[rows] / m.bin_size).astype(int)
    boxes = []
    for b in np.unique(bins):
        lo_e, hi_e = b * m.bin_size, (b + 1) * m.bin_size
        # samples within ds/2 of the bin stand for the bin's points (module docstring)
        sel = np.nonzero((se >= lo_e - m.ds / 2 - 1e-9) & (se <= hi_e + m.ds / 2 + 1e-9))[0]
        sub = hit[sel]
        cols = np.nonzero(sub.any(axis=0))[0]
        if cols.size == 0:
            continue
        ii, jj = np.nonzero(sub)
        shared = bool(np.all(ids_e[sel[ii]] == ids_a[jj]))
        boxes.append(
            (
                lo_e - m.sweep_ego,
                hi_e,
                sa[cols].min() - m.ds / 2 - m.sweep_agent,
                sa[cols].max() + m.ds / 2,
                float(shared),
            )
        )
    return np.array(boxes, dtype=float).reshape(-1, 5)


class LaneMatcher:
    """``network.get_closest_lane_index(position, heading)`` with the same answer, fewer lanes tried.

    highway-env's map matching evaluates ``lane.distance_with_heading`` on every lane of the
    network and takes the first minimum. That distance is at least the Euclidean distance from
    the position to the lane's centre line (``|lateral|`` plus the longitudinal overshoot is the
    length of a path to the nearest end point; the heading term is >= 0), hence at least the
    distance to a box around the centre line. Lanes are tried in increasing order of that bound
    and the search stops once the bound exceeds the best distance found (by more than ``tol``
    metres, for rounding): a lane left out is strictly farther, so the first minimum over all
    lanes, in the network's order, is the answer. Straight and circular lanes get boxes; any other
    lane type has the bound 0 (always tried).

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network (its lanes must not change afterwards).
    tol : float
        Rounding allowance of the bound [m].

    Examples
    --------
    >>> import gymnasium as gym, highway_env
    >>> env = gym.make("intersection-v2"); _ = env.reset(seed=0)
    >>> net = env.unwrapped.road.network
    >>> v = env.unwrapped.road.vehicles[1]
    >>> LaneMatcher(net).closest(v.position, v.heading) == net.get_closest_lane_index(v.position, v.heading)
    True
    """

    def __init__(self, network: object, tol: float = 1e-6) -> None:
        self.network = network
        self.tol = float(tol)
        self.indexes, self.lanes, boxes = [], [], []
        for _from, to_dict in network.graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    self.indexes.append((_from, _to, _id))
                    self.lanes.append(lane)
                    boxes.append(self._box(lane))
        b = np.array(boxes, dtype=float).reshape(-1, 4)
        self._lo, self._hi = b[:, :2], b[:, 2:]

    @staticmethod
    def _box(lane: object) -> tuple[float, float, float, float]:
        name = type(lane).__name__
        if name == "StraightLane":
            pts = np.array([lane.position(0.0, 0.0), lane.position(float(lane.length), 0.0)], dtype=float)
            pad = 1e-6
        elif name == "CircularLane":
            k = 64
            pts = np.array([lane.position(x, 0.0) for x in np.linspace(0.0, float(lane.length), k + 1)])
            # a chord of the arc between samples stays within the sagitta of the arc
            dphi = abs(float(lane.length) / float(lane.radius)) / k
            pad = float(lane.radius) * (1.0 - np.cos(dphi / 2)) + 1e-3
        else:
            return (-np.inf, -np.inf, np.inf, np.inf)
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def closest(self, position: np.ndarray, heading: float | None = None) -> tuple:
        """The index of the lane closest to ``position`` (``get_closest_lane_index``'s answer)."""
        p = np.asarray(position, dtype=float)
        gap = np.maximum(np.maximum(self._lo - p, p - self._hi), 0.0)
        bound = np.hypot(gap[:, 0], gap[:, 1])
        best_d, best_i = np.inf, -1
        for i in np.argsort(bound, kind="stable").tolist():
            if bound[i] - self.tol > best_d:
                break
            d = self.lanes[i].distance_with_heading(position, heading)
            if d < best_d or (d == best_d and i < best_i):
                best_d, best_i = d, i
        if best_i < 0:  # no finite distance: highway-env's argmin takes the first lane
            return self.network.get_closest_lane_index(position, heading)
        return self.indexes[best_i]
