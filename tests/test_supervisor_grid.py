"""Grid supervisor (hmhs.supervisor.grid): closed loop never enters Bad; least restrictive far away."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from hmhs.errors import ConfigError, StateError
from hmhs.pre.grid import GridPre
from hmhs.supervisor.grid import GridSupervisor

sys.path.insert(0, str(Path(__file__).parent))
from test_pre_grid import BAD, VMAX, _brake_field, braking_settings, braking_system  # noqa: E402

KEY = frozenset({"m"})


@pytest.fixture(scope="module")
def supervisor():
    # the rest state is declared (safe_states), so the hold certificate is switched off here:
    # this tests the one-period test; the hold path is tested on the wall (test_grid_wall.py)
    op = GridPre(braking_system(), braking_settings((41, 15), hold_horizon=None))
    return GridSupervisor(op, {KEY: op(KEY, BAD)}, dt=0.2)


def _simulate(sup, x0, steps, rng, adversarial=0.8):
    x = np.asarray(x0, dtype=float)
    sup.reset()
    overrides, max_p, decisions = 0, x[0], []
    for _ in range(steps):
        dec = sup.decide(KEY, x, [1.0])  # a reckless driver: full throttle
        decisions.append(dec)
        overrides += dec.overridden
        assert dec.certified, (x, dec)
        for _ in range(20):  # fine Euler inside the held step, disturbance switching at random
            d = 0.2 if rng.random() < adversarial else -0.2
            x = x + 0.01 * _brake_field(x[None], np.atleast_1d(dec.u)[None], np.array([[d]]))[0]
            x[1] = min(max(x[1], 0.0), VMAX)
            max_p = max(max_p, x[0])
    return x, max_p, overrides, decisions


def test_closed_loop_never_enters_bad(supervisor):
    rng = np.random.default_rng(5)
    for x0 in ([0.0, 0.0], [3.0, 2.0], [5.0, 1.0]):
        x, max_p, overrides, decs = _simulate(supervisor, x0, 60, rng)
        assert max_p < 10.0, "the supervised state reached the wall"
        assert overrides > 0  # the driver was stopped at some point
        assert not decs[0].overridden  # far from the wall the driver is left alone


def test_unsupervised_driver_crashes():
    # the same driver without the supervisor reaches Bad: the closed-loop test can fail
    x = np.array([0.0, 0.0])
    for _ in range(800):
        x = x + 0.01 * _brake_field(x[None], np.array([[1.0]]), np.array([[0.2]]))[0]
        x[1] = min(x[1], VMAX)
    assert BAD.contains(x)


def test_inside_capture_set_is_flagged(supervisor):
    supervisor.reset()
    dec = supervisor.decide(KEY, np.array([9.5, 3.5]), [1.0])
    assert dec.overridden and not dec.certified


def test_bad_input(supervisor):
    supervisor.reset()
    with pytest.raises(StateError):
        supervisor.decide(KEY, np.array([1.0, np.nan]), [0.0])
    with pytest.raises(StateError):
        supervisor.decide(KEY, np.array([1.0, 0.0]), [0.0, 1.0])
    with pytest.raises(ConfigError, match="estimate"):
        supervisor.decide(frozenset({"x"}), np.array([1.0, 0.0]), [0.0])
    op = supervisor.pre
    with pytest.raises(ConfigError, match="divide"):
        GridSupervisor(op, supervisor.capture, dt=0.7)


def test_decision_input_is_a_float_for_one_input_like_every_supervisor(supervisor):
    """GridSupervisor.decide returned u = array([0.5]) where OrderSupervisor returns 0.5."""
    from hmhs.examples import intersection as ix

    supervisor.reset()
    dec = supervisor.decide(KEY, np.array([1.0, 0.0]), [0.5])
    assert isinstance(dec.u, float)
    order = ix.supervisor().decide(frozenset("abc"), np.array([408.0, 15.0, 398.0, 12.0]), 0.3)
    assert isinstance(order.u, float)
