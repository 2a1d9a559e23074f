"""One supervisor protocol: every supervisor decides through ``decide(estimate, state, u_desired)``
and returns a ``SupervisorDecision`` (eq. (3)-(4))."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from hmhs.supervisor import Supervisor, SupervisorDecision
from tests.conftest import require_extra

sys.path.insert(0, str(Path(__file__).parent))


def _order():
    from hmhs.examples import intersection as ix

    sup = ix.supervisor()
    return sup, frozenset("abc"), np.array([480.0, 20.0, 470.0, 20.0]), 1.0


def _plans():
    from hmhs.examples import four_way as fw

    scene = fw.scene()
    x = np.array([-30.0, 10.0] + [-25.0, 10.0] * scene.n_agents)
    return scene.supervisor(), [frozenset(a.mode_names) for a in scene.agents], x, 1.5


def _grid():
    from hmhs.pre.grid import GridPre
    from hmhs.supervisor.grid import GridSupervisor
    from test_pre_grid import BAD, braking_settings, braking_system

    key = frozenset({"m"})
    op = GridPre(braking_system(), braking_settings((41, 15), hold_horizon=None))
    return GridSupervisor(op, {key: op(key, BAD)}, dt=0.2), key, np.array([0.5, 0.5]), 1.0


def _rss():
    require_extra("ad_rss", extra="rss")
    from hmhs.integrations.rss import RssSupervisor
    from test_rss import one_agent_scene

    return RssSupervisor(one_agent_scene()), None, np.array([470.0, 20.0, 470.0, 20.0]), 1.0


@pytest.mark.parametrize("build", [_order, _plans, _grid, _rss], ids=["order", "plans", "grid", "rss"])
def test_every_supervisor_decides_through_the_protocol(build):
    sup, estimate, x, ud = build()
    assert isinstance(sup, Supervisor)
    d = sup.decide(estimate, x, ud)
    assert isinstance(d, SupervisorDecision)
    assert np.all(np.isfinite(d.u)) and isinstance(d.overridden, bool)
    # a desired input it does not refuse is returned unchanged
    assert d.overridden or np.all(np.asarray(d.u) == ud)


def test_an_object_without_decide_is_not_a_supervisor():
    assert not isinstance(object(), Supervisor)
