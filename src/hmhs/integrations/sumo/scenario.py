"""A SUMO scenario on any network: the ego's route, the foes' routes, and what SUMO itself knows.

:func:`scenario_from_network` turns a user's ``.net.xml`` (and optionally a route file with
vehicle types and routes) into a :class:`SumoScenario`, the input of
``supervision.scenario_setup``; :func:`fourway_scenario` is the shipped four-way junction as one
such scenario.

The ego's route
    Given as edges (``ego_edges``), or drawn: the connection with the most foes (SUMO's
    junction request matrix, ``foes`` of ``<request>``) over all junctions of the network, ties
    broken by junction id and link index, extended upstream up to :data:`EGO_APPROACH` metres
    and downstream up to :data:`DOWNSTREAM` metres along the first connected lanes. Lanes are
    chosen per edge: the lowest lane indices that connect (so a multi-lane route is driven on
    one lane sequence; every vehicle drives with lane changes off).
The foes
    From the route file's routes (``<route>``, and ``<vehicle>``/``<flow>`` with a route), or,
    when it has none, generated: one foe route per connection that SUMO marks as a foe of the
    ego's connection at every junction on the ego's route (crossings and merges), extended
    upstream up to :data:`FOE_APPROACH` metres (through no other junction with conflicting
    connections) and downstream up to :data:`DOWNSTREAM` metres without entering the ego's
    lanes, except where the connection leads onto them (a merge: the foe's route then ends on
    the shared edge) or runs beside them (a neighbouring lane of the ego's edges). One vehicle
    per foe route per episode.
Vehicle types
    The route file's ``vType`` elements (``calibration.read_vtypes``; without a route file the
    shipped ones); the ego is the type ``ego`` (the shipped one when the file has none), the
    foes are the types the file's vehicles and flows use, else every other type.
    :func:`vtype_document` gives the XML SUMO loads: the vehicle types only, so that vehicles
    and flows of the user's file do not enter the simulation unsupervised.

Everything that can be wrong with a user's network or route file is a ``ConfigError`` naming the
flag (``--net``, ``--routes``, ``--ego-route``), raised before any simulation starts.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hmhs.errors import ConfigError, HmhsError, field_error

__all__ = [
    "DOWNSTREAM",
    "EGO_APPROACH",
    "FOE_APPROACH",
    "ScenarioRoute",
    "SumoScenario",
    "fourway_scenario",
    "junction_foes",
    "read_net",
    "scenario_from_network",
    "vtype_document",
]

#: Upstream length (m) the ego's drawn route is extended to, where the network has it.
EGO_APPROACH = 120.0
#: Upstream length (m) of a generated foe route, where the network has it.
FOE_APPROACH = 150.0
#: Downstream length (m) after the junction of a drawn or generated route, where the network has it.
DOWNSTREAM = 40.0
#: Largest network file read (bytes): a user's file, refused before parsing when larger.
MAX_NET_BYTES = 200_000_000
#: Most foe routes one scenario supervises (one vehicle each per episode).
MAX_FOES = 32


@dataclass(frozen=True)
class ScenarioRoute:
    """One route: its id, normal edges in driving order and the lane index used on each."""

    id: str
    edges: tuple[str, ...]
    lanes: tuple[int, ...]


@dataclass(frozen=True)
class SumoScenario:
    """Everything about a network and its traffic that a SUMO scene is built from.

    Attributes
    ----------
    name : str
    net_file : str
    vtype_file : str
        The file the vehicle types are read from (calibration).
    sumo_routes : str or None
        The route file SUMO loads (``-r``): vehicle types and, for the shipped scene, its routes.
        None: written by the caller from :func:`vtype_document` (``SumoSession`` needs a file).
    ego : ScenarioRoute
    foes : tuple of ScenarioRoute
    foe_types : tuple of str
        The vehicle types a foe is drawn from (uniformly, per episode).
    loaded_routes : tuple of str
        Route ids SUMO has from ``sumo_routes``; the others are added through libsumo.
    multilane : bool
        Some route uses a multi-lane edge (then every vehicle gets its lane and no lane changes).
    junctions : tuple of str
        Junctions with foes on the ego's route, in driving order.
    spawn : dict or None
        Fixed spawn constants (the shipped scene's); None: from the zones (``supervision``).
    """

    name: str
    net_file: str
    vtype_file: str
    sumo_routes: str | None
    ego: ScenarioRoute
    foes: tuple[ScenarioRoute, ...]
    foe_types: tuple[str, ...]
    loaded_routes: tuple[str, ...] = ()
    multilane: bool = False
    junctions: tuple[str, ...] = ()
    spawn: tuple[tuple[str, Any], ...] | None = None

    @property
    def foe_route_ids(self) -> tuple[str, ...]:
        """Foe route ids in agent order."""
        return tuple(f.id for f in self.foes)

    def with_sumo_routes(self, path: str | Path) -> SumoScenario:
        """This scenario with SUMO's route file set (the written :func:`vtype_document`)."""
        from dataclasses import replace

        return replace(self, sumo_routes=str(path))


@functools.lru_cache(maxsize=1)
def fourway_scenario() -> SumoScenario:
    """The shipped four-way junction (``data/fourway.*``) as a scenario.

    Its routes and spawn constants are the shipped ones (``episode.sample_episode``: the
    junction entry 192.8 m on every route, lane speeds 13.89, 13.89 and 8 m/s), so its
    episodes are the same as before scenarios existed.

    Examples
    --------
    >>> from hmhs.integrations.sumo.scenario import fourway_scenario
    >>> fourway_scenario().foe_route_ids
    ('cross_we', 'cross_ew', 'left_ns')
    """
    from hmhs.integrations.sumo.calibration import FOE_TYPES
    from hmhs.integrations.sumo.network import NET_FILE, ROUTE_FILE

    routes = {"ego": ("SC", "CN"), "cross_we": ("WC", "CE"), "cross_ew": ("EC", "CW"),
              "left_ns": ("NC", "CE")}
    r = {k: ScenarioRoute(k, v, (0,) * len(v)) for k, v in routes.items()}
    return SumoScenario(
        name="four-way", net_file=str(NET_FILE), vtype_file=str(ROUTE_FILE), sumo_routes=str(ROUTE_FILE),
        ego=r["ego"], foes=(r["cross_we"], r["cross_ew"], r["left_ns"]), foe_types=tuple(FOE_TYPES),
        loaded_routes=tuple(routes), junctions=("C",),
        spawn=(("ego_entry", 192.8), ("foe_entry", (192.8, 192.8, 192.8)),
               ("foe_lane_speed", (13.89, 13.89, 8.0))),
    )


def _check_file(flag: str, path: Any) -> Path:
    p = Path(str(path))
    if not p.is_file():
        raise field_error(ConfigError, flag, "must be an existing file", str(path))
    if p.stat().st_size > MAX_NET_BYTES:
        raise field_error(ConfigError, flag, f"is larger than {MAX_NET_BYTES} bytes", p.stat().st_size)
    return p


def _parse_xml(flag: str, path: Path, root_tag: str) -> ET.Element:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, UnicodeDecodeError, ValueError) as exc:
        raise field_error(ConfigError, flag, f"is not readable XML ({exc})", str(path)) from None
    if root.tag != root_tag:
        raise field_error(ConfigError, flag, f"must be a SUMO <{root_tag}> file", root.tag)
    return root


@functools.lru_cache(maxsize=4)
def read_net(net_file: str) -> Any:
    """The network (``sumolib``, internal lanes included), checked: ``ConfigError`` on ``--net``.

    Examples
    --------
    >>> from hmhs.integrations.sumo.network import NET_FILE
    >>> from hmhs.integrations.sumo.scenario import read_net
    >>> read_net(str(NET_FILE)).hasEdge("SC")
    True
    """
    import sumolib

    p = _check_file("--net", net_file)
    _parse_xml("--net", p, "net")  # refuses non-XML and entity tricks before sumolib reads it
    try:
        return sumolib.net.readNet(str(p), withInternal=True)
    except Exception as exc:  # noqa: BLE001 - sumolib raises anything on a malformed network
        raise field_error(ConfigError, "--net", f"is not a SUMO network sumolib can read ({exc})",
                          str(net_file)) from None


def _connection(lane: Any, to_lane: Any) -> Any:
    for c in lane.getOutgoing():
        if c.getToLane() is to_lane:
            return c
    return None


def junction_foes(net: Any, conn: Any) -> list[Any]:
    """The connections SUMO's junction request marks as foes of ``conn`` (its ``<request foes>``).

    Examples
    --------
    >>> from hmhs.integrations.sumo.network import NET_FILE
    >>> from hmhs.integrations.sumo.scenario import junction_foes, read_net
    >>> net = read_net(str(NET_FILE))
    >>> c = net.getLane("SC_0").getOutgoing()[0]
    >>> sorted(f.getFromLane().getID() for f in junction_foes(net, c))
    ['EC_0', 'NC_0', 'WC_0']
    """
    node = conn.getJunction()
    i = node.getLinkIndex(conn)
    if i < 0:
        return []
    out = []
    for e in node.getIncoming():
        if e.getFunction() == "internal":
            continue
        for lane in e.getLanes():
            for c in lane.getOutgoing():
                if c.getToLane().getEdge().getFunction() in ("walkingarea", "crossing"):
                    continue
                j = node.getLinkIndex(c)
                if j < 0 or j == i or c.getFromLane() is conn.getFromLane():
                    continue
                try:
                    foe = node.areFoes(i, j) or node.areFoes(j, i)
                except (KeyError, IndexError):
                    foe = False
                if foe:
                    out.append(c)
    return out


def _drivable(lane: Any) -> bool:
    return lane.allows("passenger") and lane.getEdge().getFunction() not in ("walkingarea", "crossing")


def _has_foes(node: Any) -> bool:
    try:
        return bool(node.hasFoes())
    except (AttributeError, KeyError, IndexError):
        return False


def _extend(lane: Any, length: float, upstream: bool, avoid: set[str],
            avoid_nodes: frozenset[str] = frozenset(), parallel: frozenset[str] = frozenset(),
            stop_at_conflicts: bool = False) -> list[Any]:
    """Lanes before (``upstream``) or after ``lane`` along the first connected drivable lanes,
    until ``length`` metres are covered, the network ends, a lane repeats, one is in ``avoid``
    or the next junction is in ``avoid_nodes`` (a foe route crosses the ego's route once), unless
    both lanes are on edges of ``parallel`` (the ego's edges: a neighbouring lane of the ego's,
    as before a merge or a lane drop, passes the ego's junctions beside it). With
    ``stop_at_conflicts`` it passes no junction with conflicting connections either (a foe's
    route: a driver who yields or turns at another junction first is outside the two modes)."""

    def far(c: Any) -> str:  # the junction a candidate lane would start (end) the route at
        return (c.getEdge().getFromNode() if upstream else c.getEdge().getToNode()).getID()

    out: list[Any] = []
    seen = {lane.getID()}
    cur, total = lane, 0.0
    while total < length:
        edge = cur.getEdge()
        node = (edge.getFromNode() if upstream else edge.getToNode()).getID()
        if upstream:
            cands = [c.getFromLane() for c in cur.getIncomingConnections()]
        else:
            cands = [c.getToLane() for c in cur.getOutgoing()]
        beside = edge.getID() in parallel
        if stop_at_conflicts and not beside and _has_foes(
                edge.getFromNode() if upstream else edge.getToNode()):
            break
        cands = sorted((c for c in cands if c.getID()[0] != ":" and _drivable(c)
                        and c.getID() not in seen and c.getID() not in avoid
                        and ((node not in avoid_nodes and far(c) not in avoid_nodes)
                             or (beside and c.getEdge().getID() in parallel))),
                       key=lambda x: x.getID())
        if not cands:
            break
        cur = cands[0]
        seen.add(cur.getID())
        out.append(cur)
        total += cur.getLength()
    return out[::-1] if upstream else out


def _route_of(rid: str, lanes: list[Any]) -> ScenarioRoute:
    return ScenarioRoute(rid, tuple(ln.getEdge().getID() for ln in lanes),
                         tuple(ln.getIndex() for ln in lanes))


def _lane_sequence(net: Any, flag: str, rid: str, edges: tuple[str, ...]) -> tuple[int, ...]:
    """Lowest lane indices along ``edges`` that connect (depth-first), else ``ConfigError``."""
    for e in edges:
        if not net.hasEdge(e):
            raise field_error(ConfigError, flag, f"route {rid}: no edge {e!r} in the network",
                              ",".join(edges))
        if net.getEdge(e).getFunction() == "internal":
            raise field_error(ConfigError, flag, f"route {rid}: {e!r} is an internal edge",
                              ",".join(edges))
    lanes = [net.getEdge(e).getLanes() for e in edges]

    def dfs(k: int, prev: Any) -> list[int] | None:
        if k == len(edges):
            return []
        for ln in lanes[k]:
            if not ln.allows("passenger"):
                continue
            if prev is not None and _connection(prev, ln) is None:
                continue
            rest = dfs(k + 1, ln)
            if rest is not None:
                return [ln.getIndex(), *rest]
        return None

    seq = dfs(0, None)
    if seq is None:
        bad = next((f"{a} -> {b}" for a, b in zip(edges, edges[1:], strict=False)
                    if not any(_connection(x, y) for x in lanes[edges.index(a)]
                               for y in lanes[edges.index(b)])), None)
        why = f"{bad} is not connected" if bad else "has no lane sequence a passenger car may drive"
        raise field_error(ConfigError, flag, f"route {rid} does not connect: {why}", ",".join(edges))
    return tuple(seq)


def _file_routes(root: ET.Element) -> tuple[dict[str, tuple[str, ...]], dict[str, set[str]]]:
    """Named and vehicle routes of a route file, and per route the vehicle types that use it."""
    routes: dict[str, tuple[str, ...]] = {}
    types: dict[str, set[str]] = {}
    for r in root.findall("route"):
        if r.get("id") and r.get("edges"):
            routes[r.get("id")] = tuple(r.get("edges").split())
    for v in [*root.findall("vehicle"), *root.findall("flow")]:
        rid = v.get("route")
        inline = v.find("route")
        if rid is None and inline is not None and inline.get("edges"):
            rid = f"{v.tag}_{v.get('id')}"
            routes[rid] = tuple(inline.get("edges").split())
        if rid is not None:
            types.setdefault(rid, set()).add(v.get("type", "DEFAULT_VEHTYPE"))
    return routes, types


def _connections_on(net: Any, route: ScenarioRoute) -> list[Any]:
    lanes = [net.getEdge(e).getLane(i) for e, i in zip(route.edges, route.lanes, strict=True)]
    return [_connection(a, b) for a, b in zip(lanes, lanes[1:], strict=False)]


def _draw_ego(net: Any) -> ScenarioRoute:
    best = None
    for node in sorted(net.getNodes(), key=lambda n: n.getID()):
        for e in node.getIncoming():
            if e.getFunction() == "internal":
                continue
            for lane in e.getLanes():
                for c in lane.getOutgoing():
                    if not (_drivable(c.getFromLane()) and _drivable(c.getToLane())):
                        continue
                    k = len(junction_foes(net, c))
                    key = (-k, node.getID(), node.getLinkIndex(c))
                    if k and (best is None or key < best[0]):
                        best = (key, c)
    if best is None:
        raise field_error(ConfigError, "--net", "has no junction with conflicting connections (no foe "
                          "for an ego to meet)", None)
    c = best[1]
    up = _extend(c.getFromLane(), EGO_APPROACH - c.getFromLane().getLength(), True, set())
    down = _extend(c.getToLane(), DOWNSTREAM - c.getToLane().getLength(), False, set())
    return _route_of("ego", [*up, c.getFromLane(), c.getToLane(), *down])


def scenario_from_network(net_file: str | Path, route_file: str | Path | None = None,
                          ego_edges: tuple[str, ...] | None = None) -> SumoScenario:
    """The scenario of a user's network (module docstring).

    Parameters
    ----------
    net_file : path
        A SUMO network (``netconvert`` / ``netgenerate`` output).
    route_file : path, optional
        Vehicle types (``vType``, all of ``calibration``'s attributes given) and optionally
        routes; default the shipped vehicle types, foes generated from SUMO's junction foes.
    ego_edges : tuple of str, optional
        The ego's route; default drawn through the junction connection with the most foes.

    Raises
    ------
    ConfigError
        Naming ``--net``, ``--routes`` or ``--ego-route``: a missing or unreadable file, an
        unknown edge, a route that does not connect, no junction with conflicts on the ego's
        route, no foe route, a vehicle type the calibration cannot express.

    Examples
    --------
    >>> from hmhs.integrations.sumo.network import NET_FILE
    >>> from hmhs.integrations.sumo.scenario import scenario_from_network
    >>> sc = scenario_from_network(NET_FILE, ego_edges=("SC", "CN"))
    >>> sc.junctions, len(sc.foes)
    (('C',), 3)
    """
    from hmhs.integrations.sumo.calibration import read_vtypes
    from hmhs.integrations.sumo.network import ROUTE_FILE

    net = read_net(str(net_file))
    vfile = Path(str(route_file)) if route_file is not None else ROUTE_FILE
    if route_file is not None:
        _check_file("--routes", route_file)
    root = _parse_xml("--routes", vfile, "routes")
    try:
        vt = read_vtypes(vfile)
    except HmhsError as exc:
        raise field_error(ConfigError, "--routes", str(exc), str(route_file)) from None
    for t, el in ((el.get("id"), el) for el in root.iter("vType")):
        cf = el.get("carFollowModel", "Krauss")
        if cf != "Krauss":
            raise field_error(ConfigError, "--routes", f"vType {t}: carFollowModel {cf!r} is not one "
                              "the calibration expresses (Krauss only)", cf)
    file_routes, route_types = _file_routes(root) if route_file is not None else ({}, {})
    # the ego's route
    if ego_edges is not None:
        edges = tuple(str(e).strip() for e in ego_edges)
        if not edges or any(not e for e in edges):
            raise field_error(ConfigError, "--ego-route", "must be EDGE,EDGE,... (edge ids)", ",".join(edges))
        ego = ScenarioRoute("ego", edges, _lane_sequence(net, "--ego-route", "ego", edges))
    else:
        ego = _draw_ego(net)
    conns = _connections_on(net, ego)
    junctions = []
    foe_conns: list[Any] = []
    for c in conns:
        fs = junction_foes(net, c)
        if fs:
            junctions.append(c.getJunction().getID())
            foe_conns += fs
    if not junctions:
        raise field_error(ConfigError, "--ego-route", "passes no junction with conflicting connections "
                          "(nothing to supervise)", ",".join(ego.edges))
    ego_lanes = {net.getEdge(e).getLane(i).getID() for e, i in zip(ego.edges, ego.lanes, strict=True)}
    ego_nodes = frozenset(n.getID() for e in ego.edges
                          for n in (net.getEdge(e).getFromNode(), net.getEdge(e).getToNode()))
    if file_routes:
        foes = []
        for rid, redges in file_routes.items():
            if rid == "ego" or redges == ego.edges:
                continue
            foes.append(ScenarioRoute(f"r_{rid}", redges, _lane_sequence(net, "--routes", rid, redges)))
        used = set().union(*route_types.values()) if route_types else set()
        foe_types = tuple(sorted(t for t in used if t in vt and t != "ego")) or tuple(
            sorted(t for t in vt if t != "ego"))
    else:
        foes = []
        seen: set[tuple[str, str]] = set()
        for c in foe_conns:
            a, b = c.getFromLane(), c.getToLane()
            if (a.getID(), b.getID()) in seen or not (_drivable(a) and _drivable(b)):
                continue
            seen.add((a.getID(), b.getID()))
            up = _extend(a, FOE_APPROACH - a.getLength(), True, ego_lanes, ego_nodes,
                         frozenset(ego.edges), stop_at_conflicts=True)
            down = [] if b.getID() in ego_lanes else _extend(b, DOWNSTREAM - b.getLength(), False,
                                                             ego_lanes, ego_nodes, frozenset(ego.edges))
            foes.append(_route_of(f"foe{len(foes) + 1}", [*up, a, b, *down]))
        foe_types = tuple(sorted(t for t in vt if t != "ego"))
    if not foes:
        raise field_error(ConfigError, "--routes", "has no route other than the ego's (no foe)",
                          str(route_file))
    if len(foes) > MAX_FOES:
        raise field_error(ConfigError, "--routes", f"gives more than {MAX_FOES} foe routes", len(foes))
    if not foe_types:
        raise field_error(ConfigError, "--routes", "has no vehicle type for the foes", str(route_file))
    multilane = any(net.getEdge(e).getLaneNumber() > 1 for r in (ego, *foes) for e in r.edges)
    return SumoScenario(
        name=Path(str(net_file)).name, net_file=str(net_file), vtype_file=str(vfile), sumo_routes=None,
        ego=ego, foes=tuple(foes), foe_types=foe_types, loaded_routes=(), multilane=multilane,
        junctions=tuple(dict.fromkeys(junctions)),
    )


def vtype_document(vtype_file: str | Path) -> bytes:
    """The route file SUMO loads for a user's scenario: the vehicle types only (plus the
    shipped ``ego`` type when the file has none).

    Examples
    --------
    >>> from hmhs.integrations.sumo.network import ROUTE_FILE
    >>> from hmhs.integrations.sumo.scenario import vtype_document
    >>> b"<route " in vtype_document(ROUTE_FILE)
    False
    """
    from hmhs.integrations.sumo.network import ROUTE_FILE

    root = ET.parse(str(vtype_file)).getroot()
    out = ET.Element("routes")
    ids = set()
    for el in root.iter("vType"):
        out.append(el)
        ids.add(el.get("id"))
    if "ego" not in ids:
        out.append(next(el for el in ET.parse(ROUTE_FILE).getroot().iter("vType") if el.get("id") == "ego"))
    return ET.tostring(out, encoding="utf-8", xml_declaration=True)


def spawn_of(scenario: SumoScenario, paths: dict[str, Any], zones: Any, net: Any,
             speed_factors: dict[str, float] | None = None) -> dict[str, Any]:
    """Spawn constants of an episode (``episode.sample_episode``): the shipped scene's, or from the
    zones: each vehicle starts up to 110 m (ego, at least 60 % of that) or 140 m (foe) before its
    first zone, where its route has them; the ego at most at the lowest lane speed of its
    approach. Each foe's speed cap ``foe_speed_cap`` (the vehicle's maximum speed in SUMO) is the
    lowest lane speed on its route up to the end of its zone (internal lanes included: the turn
    speeds) times the lowest ``speedFactor`` of the foe types: so a driver never brakes to slow
    down for a turn, which the two modes would read as yielding (the shipped junction signs its
    left-turner's approach at the turn speed for the same reason). ``foe_lane_speed`` is that
    cap (the spawn speed is 0.6-1.0 of it times the type's factor, clipped to the cap)."""
    if scenario.spawn is not None:
        return dict(scenario.spawn)
    ego_entry = min(z.ego[0] for z in zones)
    foe_entry = tuple(float(z.agent[0]) for z in zones)

    def lane_speeds(path: Any, until: float, internal: bool) -> list[float]:
        return [net.getLane(ln).getSpeed() for ln, off in zip(path.lanes, path.offsets, strict=True)
                if off < until and (internal or ln[0] != ":")]

    ego_sp = lane_speeds(paths["ego"], ego_entry, False) or [net.getLane(paths["ego"].lanes[0]).getSpeed()]
    sf_min = min(speed_factors.values()) if speed_factors else 1.0
    caps = tuple(float(min(lane_speeds(paths[f.id], z.agent[1], True)) * sf_min)
                 for f, z in zip(scenario.foes, zones, strict=True))
    ego_hi = min(110.0, max(ego_entry - 1e-3, 0.0))
    return {
        "ego_entry": float(ego_entry),
        "ego_range": (min(60.0, 0.6 * ego_hi), ego_hi),
        "ego_speed_cap": float(min(ego_sp)),
        "foe_entry": foe_entry,
        "foe_range": tuple((min(40.0, 0.3 * min(140.0, e)), min(140.0, e)) for e in foe_entry),
        "foe_lane_speed": caps,
        "foe_speed_cap": caps,
    }
