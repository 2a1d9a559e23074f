"""SUMO integration on the real engine (libsumo): short episodes, seconds.

Skips on a developer machine without libsumo; fails in CI (HMHS_REQUIRE_EXTRAS=1).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("libsumo", extra="sumo")

from hmhs.integrations.sumo.episode import (  # noqa: E402
    EpisodeSpec,
    NominalDriver,
    SumoSession,
)


@pytest.fixture(scope="module")
def session():
    return SumoSession(dt=0.1)


class _Open:
    """A controller that applies a fixed input sequence (checks the actuation path only)."""

    def __init__(self, us):
        self.us, self.k = us, 0

    def reset(self):
        self.k = 0

    def step(self, x, u_desired):
        class R:
            pass

        r = R()
        r.u, r.overridden = self.us[self.k], False
        self.k += 1
        return r


def _spec(foe_type, **kw):
    base = dict(seed=7, ego_pos=100.0, ego_speed=13.0, foe_types=(foe_type, "calm_yield", "calm_yield"),
                foe_pos=(87.0, 20.0, 20.0), foe_speed=(13.0, 5.0, 5.0), duration=12.0)
    base.update(kw)
    return EpisodeSpec(**base)


def test_ego_moves_exactly_as_the_sampled_model(session):
    rng = np.random.default_rng(20261216)
    us = rng.uniform(-3.0, 2.5, 40)
    spec = _spec("calm_yield", foe_pos=(20.0, 20.0, 20.0), foe_speed=(5.0, 5.0, 5.0), duration=4.0)
    r = session.run(spec, _Open(us), NominalDriver())
    p, v = r.x[:, 0], r.x[:, 1]
    dt = r.dt
    np.testing.assert_allclose(p[1:], p[:-1] + v[:-1] * dt + 0.5 * us[: len(p) - 1] * dt**2, atol=1e-9)
    np.testing.assert_allclose(v[1:], v[:-1] + us[: len(p) - 1] * dt, atol=1e-9)


def test_sumo_detects_the_collision_with_a_driver_who_ignores_the_right_of_way(session):
    # the ego keeps 13 m/s, blind; the foe from the west ignores the right of way
    r = session.run(_spec("ignore_foe", foe_pos=(87.0, 20.0, 20.0)), _Open(np.zeros(200)), NominalDriver())
    assert r.collision is not None and r.collision["with"] == "foe1"
    assert r.collision["foe_type"] == "ignore_foe"


def test_a_yielding_driver_waits_for_the_ego(session):
    # same start as the collision above, but the foe yields (SUMO's default junction model)
    r = session.run(_spec("brisk_yield", foe_pos=(87.0, 20.0, 20.0)), _Open(np.zeros(200)), NominalDriver())
    assert r.collision is None and r.crossing_time is not None
    assert r.x[:, 3].min() < 8.0  # it braked for the ego (from 13 m/s; 6.8 m/s at seed 7)
    a = r.foe_accel[:, 0]
    assert a.min() >= -4.5 - 1e-6  # brakes with at most its decel (no emergency braking here)
