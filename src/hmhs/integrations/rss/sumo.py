"""RSS in the SUMO four-way junction (``hmhs sumo evaluate --supervisors rss``).

:class:`SumoRssController` is :class:`hmhs.integrations.rss.RssSupervisor` on the junction's
scene (``hmhs.integrations.sumo.supervision.fourway_setup``: the conflict zones SUMO's lane
geometry gives, the foes' calibrated bands) with the controller interface of the SUMO loop
(``reset()``, ``step(x, u_desired) -> SumoStep``). The priority of each constellation is the
junction's right of way in SUMO's network (:func:`junction_priorities`: the request matrix of
the junction, ``sumolib``'s ``Node.forbids``): the ego's route is the major road here, so RSS
runs ``IntersectionEgoHasPriority`` for every foe. Like hmhs's SUMO controller, the applied
input is capped so that the ego's speed stays at most ``vmax`` (SUMO does not saturate a
vehicle in speed mode 0; the model does).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import sumolib  # the sumo extra: this module needs it (and the rss extra)

from hmhs.errors import ConfigError, field_error

__all__ = ["SumoRssController", "junction_priorities"]


def _route_edges(route_file: Path) -> dict[str, list[str]]:
    return {r.id: r.edges.split() for r in sumolib.xml.parse(str(route_file), "route")}


def junction_priorities(ego_route: str | None = None, foe_routes: Any = None, net_file: Any = None,
                        route_file: Any = None) -> dict[str, str]:
    """Per foe route: ``"ego"`` (the ego's connection forbids the foe's: the ego has the right of
    way), ``"object"`` (the foe's forbids the ego's) or ``"same"`` (neither, or both), from the
    request matrix of the junction the two routes share.

    Defaults: the shipped four-way network and routes (``hmhs.integrations.sumo.network``).

    Examples
    --------
    >>> junction_priorities()
    {'cross_we': 'ego', 'cross_ew': 'ego', 'left_ns': 'ego'}
    """
    from hmhs.integrations.sumo.episode import EGO_ROUTE, FOE_ROUTES
    from hmhs.integrations.sumo.network import NET_FILE, ROUTE_FILE

    net = sumolib.net.readNet(str(net_file or NET_FILE), withInternal=True)
    routes = _route_edges(Path(route_file or ROUTE_FILE))
    ego_route = ego_route or EGO_ROUTE
    foe_routes = tuple(foe_routes or FOE_ROUTES)

    def connections(route: str) -> dict[str, Any]:
        if route not in routes:
            raise field_error(ConfigError, "route", f"is not a route of {route_file or ROUTE_FILE}", route)
        edges = routes[route]
        out = {}
        for a, b in zip(edges, edges[1:], strict=False):
            ea, eb = net.getEdge(a), net.getEdge(b)
            conns = ea.getConnections(eb)
            if conns:
                out[ea.getToNode().getID()] = conns[0]
        return out

    ego = connections(ego_route)
    result = {}
    for route in foe_routes:
        foe = connections(route)
        shared = sorted(set(ego) & set(foe))
        if not shared:
            raise field_error(ConfigError, "route", f"shares no junction with {ego_route!r}", route)
        node = net.getNode(shared[0])
        ego_first = bool(node.forbids(ego[shared[0]], foe[shared[0]]))
        foe_first = bool(node.forbids(foe[shared[0]], ego[shared[0]]))
        result[route] = "ego" if ego_first and not foe_first else ("object" if foe_first and not ego_first
                                                                   else "same")
    return result


class SumoRssController:
    """RSS as a SUMO controller (module docstring).

    Parameters
    ----------
    setup : hmhs.integrations.sumo.supervision.FourwaySetup
    priorities : mapping foe route -> priority, optional
        Default: :func:`junction_priorities` (SUMO's right of way).

    Examples
    --------
    >>> from hmhs.integrations.sumo.supervision import fourway_setup
    >>> ctl = SumoRssController(fourway_setup())
    >>> ctl.reset()
    >>> ctl.step([60.0, 10.0, 60.0, 10.0, 60.0, 10.0, 60.0, 10.0], 1.0).u   # far from the junction
    1.0
    """

    def __init__(self, setup: Any, priorities: Any = None) -> None:
        from hmhs.integrations.rss.supervisor import RssSupervisor

        self.setup = setup
        self.priorities = dict(priorities if priorities is not None else junction_priorities())
        self.sup = RssSupervisor(setup.scene, self.priorities)
        self.ego_vmax = float(setup.ego_vmax)
        self.dt = float(setup.dt)
        self._estimate = setup.scene.initial_estimate
        self._flags = np.zeros(setup.scene.n_agents, dtype=bool)

    def reset(self) -> None:
        """Start an episode (fresh RSS state)."""
        self.sup.reset(1)

    def step(self, x: Any, u_desired: float) -> Any:
        """RSS's decision for SUMO's state ``x`` (path positions and speeds, ego first)."""
        from hmhs.integrations.sumo.supervision import SumoStep

        x = np.asarray(x, dtype=float)
        ud = float(u_desired)
        r = self.sup.restriction(x, 0)
        u = min(max(ud, r.u_low), r.u_high)
        u = min(u, (self.ego_vmax - float(x[1])) / self.dt)  # SUMO does not saturate at vmax
        return SumoStep(u, u != ud, self._estimate, False, float("nan"), self._flags.copy(), 0.0, 0.0)
