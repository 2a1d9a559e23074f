"""RSS as a shield of highway-env (hmhs.integrations.rss.highway) on the real libraries.

The hand-built state puts one vehicle ahead of the ego on its lane: RSS's verdict must flip at
the longitudinal safe distance computed here independently (Shalev-Shwartz et al. 2017, with
the speed cap ``max_speed_on_acceleration`` during the response time), and the shield must
then turn FASTER into SLOWER.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("gymnasium", extra="gym")
require_extra("highway_env", extra="gym")
require_extra("ad_rss", extra="rss")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402

from hmhs.errors import ConfigError  # noqa: E402
from hmhs.integrations.rss.highway import RssShield, join_zones, zone_priority  # noqa: E402
from tests.test_gymnasium_intent import _sensed  # noqa: E402


def _env(env_id="intersection-v2", **config):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(env_id)
    if config:
        env.unwrapped.configure(config)
    return env


def distance_during_response(v: float, a: float, rho: float, vmax: float) -> tuple[float, float]:
    """Distance and final speed after accelerating at ``a`` for ``rho`` s, capped at ``vmax``."""
    if v >= vmax:
        return v * rho, v
    t = min(rho, (vmax - v) / a)
    d = v * t + 0.5 * a * t * t
    return d + (rho - t) * vmax, min(vmax, v + a * rho)


def test_rss_episode_runs_and_counts_overrides():
    """A short episode through the evaluation's episode runner: RSS's record in every step,
    overrides counted, |a - a_d| summed where it overrode."""
    from hmhs.app.shield import run_episode

    env = RssShield(_env())
    row = run_episode(env, "aggressive", 3, deviation=True)
    assert row["steps"] > 3
    assert 0 <= row["overrides"] <= row["steps"]
    assert (row["abs_du"] > 0) == (row["overrides"] > 0)
    env.reset(seed=3)
    _, _, _, _, info = env.step(2)
    rss = info["shield"]["rss"]
    assert rss["constellations"] > 0 and len(rss["accel_range"]) == 2


def test_rss_shield_reads_only_what_a_sensor_gives(monkeypatch):
    """Every other vehicle wrapped so that reading its route, target speed, yielding flag or
    anything but position, speed, heading, size and crashed fails: RSS episodes still run and
    hand RSS constellations."""
    _sensed(monkeypatch)
    env = RssShield(_env())
    constellations = 0
    for seed, policy in ((3, lambda rng: 2), (11, lambda rng: int(rng.integers(3)))):
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, term, trunc, info = env.step(policy(rng))
            done = term or trunc
            constellations += info["shield"]["rss"]["constellations"]
        env.classify_crash()
    assert constellations > 0


def test_same_direction_verdict_flips_at_the_safe_distance():
    """Hand-built: the ego alone on its lane, one vehicle ahead at 3 m/s; RSS safe exactly when
    the gap exceeds d_min, and the shield overrides FASTER with SLOWER below it."""
    env = RssShield(_env(initial_vehicle_count=0, spawn_probability=0))
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    eb = env._world.ego_bounds
    lane = u.road.network.get_lane(ego.lane_index)
    lon = lane.local_coordinates(ego.position)[0]
    v_f, b_front = 3.0, 6.0  # the other's speed; its brake_max is the driver class's ACC_MAX
    d_resp, v_resp = distance_during_response(float(ego.speed), eb.accel_max, eb.response_time, eb.max_speed)
    d_min = d_resp + v_resp ** 2 / (2 * -eb.brake_min) - v_f ** 2 / (2 * b_front)
    for gap, safe in ((d_min - 0.05, False), (d_min + 0.05, True)):
        env.reset(seed=0)
        ego = u.vehicle
        u.road.vehicles = [ego]
        at = lon + gap + (ego.LENGTH + IDMVehicle.LENGTH) / 2  # the gap between the bodies
        u.road.vehicles.append(IDMVehicle(u.road, lane.position(at, 0), heading=lane.heading_at(at),
                                          speed=v_f))
        env._agents = {}
        env._observe()
        applied, overridden, admissible, _ = env.decide(2)  # FASTER
        assert env.last_rss["safe"] is safe, (gap, d_min, env.last_rss)
        assert (applied, overridden, admissible) == ((2, False, True) if safe else (0, True, True))


def test_override_rule(monkeypatch):
    """The desired action if its commanded acceleration lies in RSS's range, else the nearest
    action inside, else the strongest braking (recorded as not admissible)."""
    env = RssShield(_env())
    env.reset(seed=5)
    env.step(0)  # below the top target speed: the three actions command different accelerations
    accs = env.commanded_accelerations(env.candidates(2)[1])
    assert np.all(np.diff(accs) > 0)  # SLOWER < IDLE < FASTER
    cases = [((accs[0] - 1, accs[2] + 1), 2, (2, False, True)),      # everything allowed
             ((accs[0] - 1, (accs[1] + accs[2]) / 2), 2, (1, True, True)),  # nearest inside: IDLE
             ((accs[0] - 1, (accs[0] + accs[1]) / 2), 2, (0, True, True)),
             ((accs[0] - 2, accs[0] - 1), 1, (0, True, False))]       # none inside: brake
    for rng, desired, want in cases:
        monkeypatch.setattr(RssShield, "restriction",
                            lambda self, r=rng: {"safe": False, "accel_range": r, "constellations": 1,
                                                 "dangerous": (1,)})
        applied, overridden, admissible, _ = env.decide(desired)
        assert (applied, overridden, admissible) == want, (rng, desired)


def test_zones_and_priorities():
    boxes = np.array([[0, 2, 5, 7, 0], [2, 4, 6, 9, 0], [10, 12, 0, 1, 0], [20, 22, 20, 22, 1]], float)
    assert join_zones(boxes) == [(0.0, 4.0, 5.0, 9.0), (10.0, 12.0, 0.0, 1.0)]
    assert zone_priority(3, 1, ((0, 0), 0.0), ((50, 0), np.pi)) == "ego"
    assert zone_priority(0, 1, ((0, 0), 0.0), ((50, 0), np.pi)) == "object"
    # equal priority: highway-env's rule, the vehicle behind yields
    assert zone_priority(1, 1, ((0, -20), np.pi / 2), ((-5, 0), 0.0)) == "object"
    assert zone_priority(1, 1, ((0, -5), np.pi / 2), ((-20, 0), 0.0)) == "ego"


def test_rss_refuses_continuous_actions():
    with pytest.raises(ConfigError, match="DiscreteMetaAction"):
        RssShield(_env("intersection-v1", action={"type": "ContinuousAction", "longitudinal": True,
                                                   "lateral": False})).reset(seed=0)


@pytest.mark.parametrize(("args", "field"), [
    (["--variants", "none,rsss"], "--variants"),
    (["--variants", "rss,rss"], "--variants"),
    (["--variants", "estimator,rss", "--env", "intersection-v1"], "--variants"),
])
def test_bad_rss_variants_one_line_exit_2(args, field, tmp_path):
    from typer.testing import CliRunner

    from hmhs.cli import app

    argv = ["shield", "evaluate", "--no-render", "--no-progress", "--episodes", "1",
            "--out", str(tmp_path / "o"), *args]
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and field in lines[0], res.output
    assert not (tmp_path / "o" / "chunks").exists()


def test_rss_without_the_extra_is_refused(monkeypatch, tmp_path):
    import importlib.util

    from typer.testing import CliRunner

    from hmhs.cli import app

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "ad_rss" else real(name, *a))
    res = CliRunner().invoke(app, ["shield", "evaluate", "--no-render", "--no-progress", "--episodes",
                                   "1", "--out", str(tmp_path / "o"), "--variants", "estimator,rss"])
    assert res.exit_code == 2, res.output
    assert res.output.strip().count("\n") == 0 and "hmhs[rss]" in res.output


def test_evaluation_with_rss_reports_the_claim(tmp_path):
    """Two paired episodes through ``hmhs shield evaluate``: the rss rows, |a - a_d|, and the
    claim's status for each policy and pooled."""
    from typer.testing import CliRunner

    from hmhs.cli import app

    res = CliRunner().invoke(app, ["shield", "evaluate", "--no-render", "--no-progress", "--episodes", "2",
                                   "--chunk-size", "2", "--out", str(tmp_path / "o"),
                                   "--variants", "none,estimator,rss", "--seed", "1"])
    assert res.exit_code == 0, res.output
    import json

    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    for policy in ("random", "aggressive", "all"):
        c = m[f"{policy}/rss_comparison"]
        assert c["status"] in ("holds", "contradicted", "not significant")
        assert "estimator<rss (override step share)" in c["checks"]
    assert m["random/none"]["mean_abs_du"] == 0.0
    assert m["aggressive/rss"]["mean_abs_du"] >= 0.0
    assert "claim 'hmhs overrides less than rss at no more collisions'" in res.output


def test_claim_on_hand_made_rows():
    """The claim's status from paired rows: fewer overrides and no more crashes -> holds; more
    overrides -> contradicted; fewer overrides but more crashes -> contradicted."""
    from hmhs.app.shield import rss_comparison

    rng = np.random.default_rng(0)

    def rows(overrides, crashed):
        return [{"overrides": int(o), "steps": 20, "crashed": bool(c), "arrived": False,
                 "time_to_goal": np.nan, "abs_du": 3.0 * float(o)}
                for o, c in zip(overrides, crashed, strict=True)]

    n = 200
    base = rng.integers(4, 12, n)
    none, some = np.zeros(n, bool), rng.random(n) < 0.2
    assert rss_comparison(rows(base - 3, none), rows(base, some))["status"] == "holds"
    assert rss_comparison(rows(base + 3, none), rows(base, some))["status"] == "contradicted"
    assert rss_comparison(rows(base - 3, some), rows(base, none))["status"] == "contradicted"
    c = rss_comparison(rows(base - 3, none), rows(base, some))
    k = int(some.sum())
    assert c["crashes"] == {"estimator": 0, "rss": k, "rss_only": k, "estimator_only": 0}
