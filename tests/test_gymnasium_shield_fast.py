"""The Gymnasium shield's per-step fast paths give the same values as the general forms.

Each fast path (one-point lane allowances and offsets, the closest-lane search by a distance
bound, the plan-speed and contact-run kernels) is compared exactly (``==``, no tolerance) with
the form it replaces, and whole shielded episodes are compared with digests recorded from the
shield before those fast paths existed (every step's decision record and observation).
"""

from __future__ import annotations

import hashlib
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

from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings  # noqa: E402
from hmhs.integrations.gymnasium.geometry import LaneMatcher, Path, ZoneMargins  # noqa: E402
from hmhs.integrations.gymnasium.intent import full_routes  # noqa: E402
from hmhs.integrations.gymnasium.plans import MetaActionEgo, _contact_runs  # noqa: E402
from tests.test_gymnasium_shield import rule_speeds  # noqa: E402


def _env(version: str = "intersection-v2"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(version)
    env.reset(seed=0)
    return env


def _paths(net):
    return [Path.from_route(net, list(r)) for r in full_routes(net)]


def test_one_point_allowances_and_offsets_equal_the_array_forms():
    net = _env().unwrapped.road.network
    rng = np.random.default_rng(3)
    narrow = ZoneMargins(ext_far=0.05, inner_inside=((1.0, 0.2), (np.inf, 0.9)))
    for path in _paths(net):
        s = np.concatenate([rng.uniform(-5.0, path.length + 5.0, 300),
                            [0.0, path.length], [x for c in path.curves for x in c[:2]]])
        for m in (ZoneMargins(), narrow):
            left, right = m.ext_lat(path, s)
            fast = np.array([m.ext_lat_at(path, x) for x in s])
            assert np.array_equal(fast[:, 0], left) and np.array_equal(fast[:, 1], right)
        for x in s[:60]:
            p = rng.uniform(-60.0, 60.0, 2)
            # the array form the one-point offset replaces
            xy, heading, _ = path.sample(np.array([x]))
            n = np.array([-np.sin(heading[0]), np.cos(heading[0])])
            assert path.offset_left(p, x) == (float(np.dot(p - xy[0], n)), float(heading[0]))


@pytest.mark.parametrize("version", ["intersection-v2", "intersection-v0"])
def test_lane_matcher_gives_highway_envs_closest_lane(version):
    net = _env(version).unwrapped.road.network
    matcher = LaneMatcher(net)
    rng = np.random.default_rng(4)
    lanes = [lane for _, d in net.graph.items() for _, ls in d.items() for lane in ls]
    for k in range(3000):
        if k % 2:  # near a lane: the ties and near-ties that matter
            lane = lanes[rng.integers(len(lanes))]
            p = np.asarray(lane.position(rng.uniform(-3.0, lane.length + 3.0), rng.normal(0.0, 2.0)))
        else:
            p = rng.uniform(-110.0, 110.0, 2)
        h = float(rng.uniform(-np.pi, np.pi))
        assert matcher.closest(p, h) == net.get_closest_lane_index(p, h)
        assert matcher.closest(p) == net.get_closest_lane_index(p)


def test_plan_speed_kernel_equals_the_period_by_period_rules_exactly():
    model = MetaActionEgo((0.0, 4.5, 9.0), 0.6, 1 / 15, 15)
    H, m = 7, np.array([0, 1, 3, np.inf])
    rng = np.random.default_rng(5)
    for v0, t0 in [(9.0, 9.0), (0.0, 0.0), (2.25, 4.5), (6.75, 9.0)] + [
        (float(rng.uniform(-0.5, 10.0)), float(rng.choice(model.target_speeds))) for _ in range(20)
    ]:
        sp = model.plan_speeds(v0, t0, model.actions, m, H)
        for i, a in enumerate(model.actions):
            for j, mj in enumerate(m):
                assert np.array_equal(sp[i, j], rule_speeds(model, v0, t0, a, mj, H))


def test_contact_runs_equal_searchsorted():
    rng = np.random.default_rng(6)
    for _ in range(50):
        P, K, B = 4, int(rng.integers(1, 40)), int(rng.integers(1, 30))
        hi = np.cumsum(rng.choice([0.0, 0.5, 1.0], (P, K)), axis=1)
        lo = hi - rng.choice([0.0, 0.25], (P, 1))
        elo = rng.choice(np.concatenate([hi.ravel(), rng.uniform(-2, K, 10)]), B)
        ehi = elo + rng.choice([0.0, 0.5, 3.0], B)
        k1, k2 = np.empty((P, B), np.int64), np.empty((P, B), np.int64)
        _contact_runs(hi, lo, elo, ehi, k1, k2)
        for p in range(P):
            assert np.array_equal(k1[p], np.searchsorted(hi[p], elo, side="left"))
            assert np.array_equal(k2[p], np.searchsorted(lo[p], ehi, side="right") - 1)


def _digest(version: str, intent: str, seeds, policy: str) -> str:
    """Every step's decision record (vehicle ids replaced by their order) and observation."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = SafetyShield(gym.make(version), ShieldSettings(intent=intent))
    h = hashlib.sha256()
    rng = np.random.default_rng(0)

    def record(sh):
        sh = dict(sh, agents=list(sh["agents"].values()),
                  violations=[(v["vehicle"] == "ego", v["what"]) for v in sh["violations"]])
        h.update(repr(sh).encode())

    for seed in seeds:
        _, info = env.reset(seed=seed)
        record(info["shield"])
        done = False
        while not done:
            action = 2 if policy == "aggressive" else int(rng.integers(3))
            obs, _, term, trunc, info = env.step(action)
            record(info["shield"])
            h.update(np.asarray(obs).tobytes())
            h.update(repr(env.classify_crash()).encode())
            done = term or trunc
    return h.hexdigest()[:16]


# recorded with the shield before its fast paths (commit da94ce1; every step's record and
# observation) with highway-env 1.12.2, gymnasium 1.4.0, numpy 2.4.6: the digests hold float
# reprs and observation bytes, so other library versions give other digests
RECORDED = {
    ("intersection-v2", "estimated", "aggressive"): "50076f31c4b49fd8",
    ("intersection-v0", "estimated", "random"): "6a67a5c25ad4c04f",
    ("intersection-v2", "oracle", "random"): "d4b989abec14092b",
}


@pytest.mark.parametrize("key", sorted(RECORDED))
def test_episodes_equal_the_recorded_ones(key):
    version, intent, policy = key
    assert _digest(version, intent, range(100, 102), policy) == RECORDED[key]
