"""Observation-only supervision and the route estimator of the Gymnasium shield; env versions.

The shield's default decides from what a sensor stack gives (position, speed, heading, size,
whether crashed, and the map); the test wraps every other vehicle so that reading anything else
(its route, destination, target speed, yielding flag, colour, timers, random generator) fails,
and checks the negative control: the oracle variant, which reads routes, fails under the same
wrapping.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("gymnasium", extra="gym")
require_extra("highway_env", extra="gym")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401

from hmhs.errors import ConfigError  # noqa: E402
from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings  # noqa: E402
from hmhs.integrations.gymnasium.calibration import check_route_estimator  # noqa: E402
from hmhs.integrations.gymnasium.geometry import Path  # noqa: E402
from hmhs.integrations.gymnasium.intent import RouteEstimator, full_routes, route_key  # noqa: E402

#: what a sensor stack gives about another vehicle
OBSERVABLE = {"position", "speed", "heading", "velocity", "direction", "LENGTH", "WIDTH", "crashed"}


class ReadForbidden(AssertionError):
    pass


class Sensed:
    """Another vehicle as a sensor sees it: reading any other attribute fails."""

    def __init__(self, vehicle):
        object.__setattr__(self, "_v", vehicle)

    def __getattr__(self, name):
        if name in OBSERVABLE:
            return getattr(object.__getattribute__(self, "_v"), name)
        raise ReadForbidden(f"the shield read {name!r} of another vehicle")

    def __setattr__(self, name, value):
        raise ReadForbidden(f"the shield wrote {name!r} of another vehicle")


def _env(env_id="intersection-v2", **config):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(env_id)
    if config:
        env.unwrapped.configure(config)
    return env


def _sensed(monkeypatch):
    cache: dict[int, tuple] = {}

    def road_vehicles(self):
        u = self.env.unwrapped
        out = []
        for v in u.road.vehicles:
            if v is u.vehicle:
                continue
            if id(v) not in cache or cache[id(v)][0] is not v:
                cache[id(v)] = (v, Sensed(v))
            out.append(cache[id(v)][1])
        return out

    monkeypatch.setattr(SafetyShield, "_road_vehicles", road_vehicles)


@pytest.mark.parametrize("env_id", ["intersection-v2", "intersection-v0"])
def test_default_shield_reads_only_what_a_sensor_gives(monkeypatch, env_id):
    """Shielded episodes (aggressive and random actions, seeds 3 and 11) with every other vehicle
    wrapped: no forbidden read, and the shield still models vehicles with estimated routes."""
    _sensed(monkeypatch)
    env = SafetyShield(_env(env_id))
    modelled = 0
    for seed, action in ((3, lambda rng: 2), (11, lambda rng: int(rng.integers(3)))):
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, term, trunc, info = env.step(action(rng))
            done = term or trunc
            modelled += len(info["shield"]["agents"])
            agents = info["shield"]["agents"].values()
            assert all(isinstance(a["routes"], tuple) and a["routes"] for a in agents)
        env.classify_crash()
    assert modelled > 0


def test_oracle_reads_routes_negative_control(monkeypatch):
    """The same wrapping makes the oracle variant fail: it reads the vehicles' routes."""
    _sensed(monkeypatch)
    env = SafetyShield(_env(), ShieldSettings(intent="oracle"))
    with pytest.raises(ReadForbidden, match="route|lane_index"):
        env.reset(seed=3)


def test_route_estimator_keeps_the_true_route_and_narrows():
    """Def. 10 on real episodes (seed 0, 8 episodes of v2, random actions): the true exit is in
    every estimate, and some estimates are down to one route (inside or after the junction)."""
    out = check_route_estimator(_env(), 8, seed=0)
    print(out)
    assert out["observations"] > 300
    assert out["excluded"] == 0
    assert 0.05 < out["resolved"] < 1.0
    assert out["outside_band"] == 0 and out["accel_max"] <= 6.0 + 1e-9
    assert out["yield_samples"] > 0 and out["yield_accel_max"] <= -6.0 + 1e-9


def test_route_estimator_excludes_the_other_arcs_inside_the_turn():
    """A body on the right-turn arc of entry 0, 8 m in, with the arc's heading: only the right
    turn is left; at the start of the junction all three exits are still possible; a body far
    off every lane keeps its previous estimate (and counts as inconsistent)."""
    env = _env()
    env.reset(seed=0)
    net = env.unwrapped.road.network
    routes = full_routes(net)
    paths = tuple(Path.from_route(net, list(r)) for r in routes)
    est = RouteEstimator(routes, paths)
    lane = net.get_lane(("o0", "ir0", 0))
    got = est.update(lane.position(99.0, 0.0), lane.heading_at(99.0))
    assert sorted(route_key(routes[i]) for i in got) == [("o0", "o1"), ("o0", "o2"), ("o0", "o3")]
    exits = {}
    for i in got:
        exits[route_key(routes[i])] = paths[i].lane_ids[1]
    right = [k for k, lid in exits.items() if np.isfinite(getattr(net.get_lane(lid), "radius", np.inf))
             and net.get_lane(lid).radius < 10]
    assert len(right) == 1
    arc = net.get_lane(exits[right[0]])
    got = est.update(arc.position(8.0, 0.0), arc.heading_at(8.0))
    assert [route_key(routes[i]) for i in got] == right
    before = est.inconsistent
    assert est.update(np.array([500.0, 500.0]), 0.0) == got and est.inconsistent == before + 1
    frozen = RouteEstimator(routes, paths, narrow=False)
    frozen.update(lane.position(99.0, 0.0), lane.heading_at(99.0))
    assert len(frozen.update(arc.position(8.0, 0.0), arc.heading_at(8.0))) == 3


def test_env_versions():
    """v2 (leaders seen across connected lanes) and v0 run shielded; v1's default action steers,
    which the shield refuses in one line; v1 with the longitudinal continuous action runs; a
    dynamical (friction) vehicle is refused."""
    for env_id in ("intersection-v2", "intersection-v0"):
        env = SafetyShield(_env(env_id))
        env.reset(seed=1)
        _, _, _, _, info = env.step(2)
        assert "shield" in info
    assert _env("intersection-v2").unwrapped.config["neighbour_vehicles_connected_lanes"]
    with pytest.raises(ConfigError, match="env.action"):
        SafetyShield(_env("intersection-v1")).reset(seed=0)
    long_only = {"type": "ContinuousAction", "longitudinal": True, "lateral": False}
    env = SafetyShield(_env("intersection-v1", action=long_only, destination="o2"))
    env.reset(seed=2)
    # the kinematic ego has no route of its own: its path is the straight crossing to o2 (it
    # once ended at the stop line, so the shield saw no zone at all)
    assert env._ego_path.length > 200
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert -1.0 <= float(np.ravel(info["shield"]["applied"])[0]) <= 1.0
    with pytest.raises(ConfigError, match="env.config.destination"):
        SafetyShield(_env("intersection-v1", action=long_only, destination="o1")).reset(seed=0)
    with pytest.raises(ConfigError, match="env.action.dynamical"):
        dyn = dict(long_only, dynamical=True)
        SafetyShield(_env("intersection-v1", action=dyn, destination="o2")).reset(seed=0)


def test_bad_intent_names_the_field():
    with pytest.raises(ConfigError, match="intent"):
        ShieldSettings(intent="psychic")
    with pytest.raises(ConfigError, match="intent_margin"):
        ShieldSettings(intent_margin=-1.0)


def test_clairvoyant_bound_reaches_what_the_policy_reaches():
    """The clairvoyant search on v2: where the aggressive policy arrives unshielded (seed 3) it
    arrives with no deviation, the same step count; where the random policy does not arrive
    (seed 5) it finds a crash-free arrival by deviating; an arrival found is never a crash."""
    from hmhs.app.shield import _make_env, clairvoyant_episode, run_episode

    plain = SafetyShield(_make_env("intersection-v2"), enforce=False)
    r = run_episode(plain, "aggressive", 3)
    c = clairvoyant_episode("intersection-v2", "aggressive", 3)
    assert r["arrived"] and not r["crashed"]
    assert c["arrived"] and c["overrides"] == 0 and c["steps"] == r["steps"]
    r = run_episode(plain, "random", 5)
    c = clairvoyant_episode("intersection-v2", "random", 5)
    assert not r["arrived"] and c["arrived"] and not c["crashed"] and c["overrides"] >= 1
