"""hmhs.system_loop: a generic closed loop for any HiddenModeSystem, any supervisor (issue 14)."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from hmhs.errors import ConfigError, StateError  # noqa: E402
from hmhs.sets import Box  # noqa: E402
from hmhs.system_loop import simulate_system  # noqa: E402
from tests.wall_model import AB, WallParams, wall_system  # noqa: E402


def test_unsupervised_reckless_driver_crashes_and_is_recorded():
    p = WallParams()
    s = wall_system(p)
    sb = Box([-np.inf, 0.0], [np.inf, p.vmax])
    res = simulate_system(
        s, [0.0, 0.0], 60, 0.2, driver=lambda k, t, x: [p.u_high], mode="a", seed=3, state_bounds=sb
    )
    assert res.entered_unsafe
    assert res.states.shape == (61, 2) and res.path.shape == (601, 2) and res.inputs.shape == (60, 1)
    assert not res.overridden.any() and res.modes == ("a",) * 60 and res.estimates[0] == frozenset("ab")
    assert np.all(np.diff(res.states[:, 0]) >= 0) and res.states[:, 1].max() <= p.vmax + 1e-9


def test_exact_supervisor_and_plot_of_analytic_sets(tmp_path):
    """Any supervisor with decide(): an analytic braking rule on the stopping-distance set."""
    p = WallParams()
    s = wall_system(p)
    a = p.decel(AB)

    class Brake:
        def decide(self, estimate, x, u_desired):
            v1 = min(x[1] + 0.2 * (p.u_high + p.beta_a + p.d_bar), p.vmax)
            ok = x[0] + 0.2 * v1 + v1**2 / (2 * a) < p.wall
            from types import SimpleNamespace

            return SimpleNamespace(u=u_desired if ok else p.u_low, overridden=not ok)

    class StoppingSet:
        dim = 2

        def contains(self, pts):
            pts = np.asarray(pts)
            return pts[..., 0] + pts[..., 1] ** 2 / (2 * a) >= p.wall

    res = simulate_system(
        s, [0.0, 1.0], 120, 0.2, driver=lambda k, t, x: p.u_high, supervisor=Brake(),
        capture={AB: StoppingSet()}, seed=7, state_bounds=Box([-np.inf, 0.0], [np.inf, p.vmax]),
    )
    assert not res.entered_unsafe and res.overridden.any()
    fig = res.plot()
    fig.savefig(tmp_path / "loop.png", dpi=70)
    assert fig.axes[0].get_xlabel() == "p"


def test_bad_input():
    s = wall_system()
    with pytest.raises(StateError, match="x0"):
        simulate_system(s, [0.0], 5, 0.1, driver=lambda k, t, x: [0.0])
    with pytest.raises(ConfigError, match="dt"):
        simulate_system(s, [0.0, 0.0], 5, 0.0, driver=lambda k, t, x: [0.0])
    with pytest.raises(ConfigError, match="supervisor"):
        simulate_system(s, [0.0, 0.0], 5, 0.1, driver=lambda k, t, x: [0.0], supervisor=object())
    with pytest.raises(StateError, match="driver"):
        simulate_system(s, [0.0, 0.0], 5, 0.1, driver=lambda k, t, x: [0.0, 1.0])
