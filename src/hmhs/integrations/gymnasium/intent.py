"""Route intent of highway-env's drivers as a hidden mode, estimated from what a sensor sees.

A driver in an ``IntersectionEnv`` gets a random exit when it appears and keeps it (its
``route``). A supervisor that decides from a sensor stack does not see it: it sees the vehicle's
position, speed and heading, and has the map (the lane geometry). The exit is therefore a hidden
mode of the driver; its conflict zones with the controlled vehicle depend on it.

*Hypotheses.* The full routes of the network: entry lane ``o k -> ir k``, one junction lane
``ir k -> il j`` and the exit lane ``il j -> o j`` (``j != k``): 12 routes for highway-env's
4-way junction (:func:`full_routes`).

*Consistency* (:func:`consistent`). A vehicle is consistent with a route when its body lies
within the footprint allowances of the conflict zones on that route's path
(:class:`~hmhs.integrations.gymnasium.geometry.ZoneMargins`, the same allowances that size the
zones and that the shield's monitor checks every step) widened by ``margin``, and its projection
lies on the path. So the true route is excluded only if the vehicle leaves the footprint model of
its own path by more than ``margin``, which the monitor would report as a model violation.

*Estimator* (:class:`RouteEstimator`, Def. 10 of the paper): the estimate is the set of routes
consistent with every observation so far (routes do not change, so there are no mode switches:
Reach of a route is itself and the estimate is an intersection over time). On the incoming
lane all routes from that entry are possible (the junction lanes start together); inside the
junction the wrong arcs are excluded once the body, moving with the heading of its own arc,
leaves their allowance, a few metres into the turn. An observation consistent with none of the
current estimate leaves the estimate unchanged (counted as inconsistent), and neither a crashed
vehicle (pushed by the impact) nor a nearly stopped one (highway-env's stopped drivers roll back
and turn their body on the spot) narrows it. Since the estimate only shrinks, the union of the
zones of its routes only shrinks, and a plan feasible against the larger union stays feasible
against the smaller one: the recursive-feasibility argument of the plans is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hmhs.integrations.gymnasium.geometry import Path, ZoneMargins, footprint_extent


def full_routes(network: object) -> tuple[tuple, ...]:
    """Every entry-to-exit route of a highway-env 4-way junction network (``((from, to, id), ...)``).

    Examples
    --------
    >>> import gymnasium as gym, highway_env, warnings
    >>> env = gym.make("intersection-v2"); _ = env.reset(seed=0)
    >>> routes = full_routes(env.unwrapped.road.network)
    >>> len(routes), routes[0][0]
    (12, ('o0', 'ir0', 0))
    """
    out = []
    for k in range(4):
        for d in range(4):
            if d == k:
                continue
            nodes = network.shortest_path(f"ir{k}", f"o{d}")
            legs = tuple((a, b, 0) for a, b in zip(nodes[:-1], nodes[1:], strict=True))
            out.append(((f"o{k}", f"ir{k}", 0),) + legs)
    return tuple(out)


def route_key(route: tuple) -> tuple[str, str]:
    """``(entry node, exit node)`` of a full route, e.g. ``("o0", "o1")``."""
    return (route[0][0], route[-1][1])


def consistent(
    path: Path,
    position: np.ndarray,
    heading: float,
    dims: tuple[float, float],
    margins: ZoneMargins,
    margin: float,
    hint: int = 0,
) -> tuple[bool, float, int, float]:
    """Whether a body at ``position`` with ``heading`` lies on ``path`` within the allowances.

    Returns ``(ok, s, lane number, excess)``: ``excess`` is how far the body reaches beyond the
    allowance on its worse side [m] (negative inside); ``ok`` iff ``excess <= margin``, the
    projection lies within the path (up to ``margin`` beyond either end) and the body points
    along the path (heading error below 90 degrees: a body on the adjacent lane of the opposite
    direction is not on this path, and the footprint extent assumes such headings).

    Examples
    --------
    >>> import gymnasium as gym, highway_env
    >>> env = gym.make("intersection-v2"); _ = env.reset(seed=0)
    >>> net = env.unwrapped.road.network
    >>> path = Path.from_route(net, list(full_routes(net)[0]))
    >>> lane = path.lanes[0]
    >>> bool(consistent(path, lane.position(10.0, 0.0), lane.heading_at(10.0), (5.0, 2.0),
    ...                 ZoneMargins(), 0.5)[0])
    True
    """
    s, _, j = path.locate(position, hint)
    on = -margin <= s <= path.length + margin
    lat_left, lane_heading = path.offset_left(position, min(max(float(s), 0.0), path.length))
    herr = (heading - lane_heading + np.pi) % (2 * np.pi) - np.pi
    ext_l, ext_r, _ = footprint_extent(lat_left, herr, dims[0], dims[1])
    allow_l, allow_r = margins.ext_lat_at(path, s)
    excess = float(max(float(ext_l) - allow_l, float(ext_r) - allow_r))
    along = abs(herr) < np.pi / 2
    return bool(on and along and excess <= margin), float(s), int(j), excess


@dataclass
class RouteEstimator:
    """Set-valued estimator of one driver's route (module docstring; Def. 10 of the paper).

    Parameters
    ----------
    routes : tuple
        The hypotheses (:func:`full_routes`).
    paths : tuple of Path
        Their paths.
    margins : ZoneMargins
        Footprint allowances of the zones.
    margin : float
        Extra allowance before a route is excluded [m].
    min_speed : float
        Observations below this speed do not narrow the estimate [m/s] (:meth:`update`).
    narrow : bool
        ``False``: the estimate stays what the first observation allowed (the worst case over
        the routes from the entry seen; no estimation).

    Examples
    --------
    >>> import gymnasium as gym, highway_env
    >>> env = gym.make("intersection-v2"); _ = env.reset(seed=0)
    >>> net = env.unwrapped.road.network
    >>> routes = full_routes(net)
    >>> est = RouteEstimator(routes, tuple(Path.from_route(net, list(r)) for r in routes))
    >>> lane = net.get_lane(("o0", "ir0", 0))
    >>> sorted(route_key(routes[i]) for i in est.update(lane.position(20.0, 0.0), lane.heading_at(20.0)))
    [('o0', 'o1'), ('o0', 'o2'), ('o0', 'o3')]
    """

    routes: tuple
    paths: tuple
    margins: ZoneMargins = field(default_factory=ZoneMargins)
    margin: float = 1.0
    narrow: bool = True
    min_speed: float = 0.5
    dims: tuple = (5.0, 2.0)
    estimate: frozenset | None = None
    hints: dict = field(default_factory=dict)
    s: dict = field(default_factory=dict)
    inconsistent: int = 0

    def update(
        self, position: np.ndarray, heading: float, *, speed: float = np.inf, crashed: bool = False
    ) -> frozenset:
        """Take one observation; return the indices of the routes still possible.

        Only an observation at ``speed >= min_speed`` narrows the estimate: a vehicle stopped
        close behind its leader rolls back and turns its body on the spot (highway-env's bicycle
        model), outside its lane's footprint model.
        """
        candidates = range(len(self.routes)) if self.estimate is None else sorted(self.estimate)
        ok = set()
        for i in candidates:
            good, s, j, _ = consistent(
                self.paths[i], position, heading, self.dims, self.margins, self.margin, self.hints.get(i, 0)
            )
            self.hints[i] = j
            self.s[i] = s
            if good:
                ok.add(i)
        if self.estimate is None:
            self.estimate = frozenset(ok) if ok else frozenset(candidates)
            if not ok:
                self.inconsistent += 1
        elif self.narrow and not crashed and speed >= self.min_speed:
            if ok:
                self.estimate = frozenset(ok)
            else:
                self.inconsistent += 1
        return self.estimate
