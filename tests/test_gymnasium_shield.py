"""The Gymnasium safety shield (hmhs.integrations.gymnasium) on the real highway-env environment.

Cross-checks against independent methods: occupancy windows against Euler simulations of random
band signals; the ego model against highway-env's own vehicles; feasibility against a plain loop;
conflict zones against a dense footprint test; then a few real episodes (seeds printed).
"""

from __future__ import annotations

import json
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

from hmhs.errors import ConfigError, ModelError  # noqa: E402
from hmhs.integrations.gymnasium import SafetyShield, ShieldSettings, ZoneMargins, conflict_boxes  # noqa: E402
from hmhs.integrations.gymnasium.geometry import Path, _overlap  # noqa: E402
from hmhs.integrations.gymnasium.plans import (  # noqa: E402
    AccelerationEgo,
    MetaActionEgo,
    agent_windows,
    plan_positions,
    plans_feasible,
)


def _env(env_id="intersection-v0", **config):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(env_id)
    if config:
        env.unwrapped.configure(config)
    return env


def test_agent_windows_contain_every_euler_trajectory():
    """Random agents, random piecewise-constant accelerations in the band, random path rates in
    [rho_lo v - eps, rho_hi v]: whenever the Euler position is in [alo, ahi], the time is in the
    window (seed printed)."""
    seed = 1301
    print("seed", seed)
    rng = np.random.default_rng(seed)
    h, rho, eps = 1 / 15, (0.95, 1.12), 0.5
    n = 400
    s0 = rng.uniform(-40, 10, n)
    vmax = rng.uniform(5, 12, n)
    v0 = rng.uniform(0, 1, n) * vmax
    a_lo, a_hi = -6.0, 6.0
    alo = rng.uniform(0, 20, n)
    ahi = alo + rng.uniform(0.5, 10, n)
    t_in, t_out = agent_windows(s0, v0, vmax, a_lo, a_hi, alo, ahi, rho, eps)
    s, v = s0.copy(), v0.copy()
    hits = 0
    for k in range(1, 300):
        a = np.where(rng.random(n) < 0.3, rng.choice([a_lo, a_hi], n), rng.uniform(a_lo, a_hi, n))
        r = rng.uniform(rho[0], rho[1], n)
        s = s + h * np.maximum(r * v - rng.uniform(0, eps, n) * (v < 3), 0.0)
        v = np.clip(v + h * a, 0.0, vmax)
        inside = (s >= alo) & (s <= ahi)
        t = k * h
        assert np.all(~inside | ((t >= t_in - 1e-9) & (t <= t_out + 1e-9)))
        hits += inside.sum()
    assert hits > 1000  # the check is not vacuous


def test_windows_negative_control():
    """Shrinking the band makes the same check fail: the test above can fail."""
    rng = np.random.default_rng(7)
    s0, v0 = np.zeros(50), np.full(50, 5.0)
    t_in, _ = agent_windows(s0, v0, 10.0, -1.0, 1.0, 20.0, 25.0)  # claims a <= 1
    s, v, early = s0.copy(), v0.copy(), False
    for k in range(1, 60):
        s = s + v / 15
        v = np.minimum(v + 6.0 / 15, 10.0)  # the real agent accelerates at 6
        early |= np.any((s >= 20.0) & (k / 15 < t_in - 1e-9))
    assert early
    del rng


@pytest.mark.parametrize("actions", [[2, 2, 0, 0, 1], [0, 0, 2, 1, 2], [1, 2, 1, 0, 2]])
def test_meta_action_ego_replicates_highway_env(actions):
    """MetaActionEgo predicts the ego's speeds at every substep exactly (real MDPVehicle)."""
    env = _env()
    env.reset(seed=3)
    u = env.unwrapped
    ego = u.vehicle
    model = MetaActionEgo(tuple(ego.target_speeds), 1 / ego.KP_A, 1 / 15, 15)
    road = u.road
    for a in actions:
        v0, target0 = ego.speed, ego.target_speed
        pred = model.speeds(v0, target0, (model.actions[a],), "IDLE", 1)[0]
        seen = []
        orig = road.step

        def step(dt, orig=orig, seen=seen):
            orig(dt)
            seen.append(ego.speed)

        road.step = step
        _, _, term, trunc, _ = env.step(a)
        road.step = orig
        np.testing.assert_allclose(seen, pred, rtol=0, atol=1e-9)
        if term or trunc:
            break


def test_acceleration_ego_replicates_highway_env():
    """AccelerationEgo predicts the continuous-action ego's speeds exactly (real Vehicle)."""
    env = _env(action={"type": "ContinuousAction", "longitudinal": True, "lateral": False}, destination="o2")
    env.reset(seed=4)
    u = env.unwrapped
    ego = u.vehicle
    lo, hi = u.action_type.acceleration_range
    model = AccelerationEgo(lo, hi, 10.0, 1 / 15, 15)
    for x in (0.6, -0.3, -1.0, 0.2):
        v0 = ego.speed
        a = lo + (x + 1) / 2 * (hi - lo)
        pred = model.speeds(v0, np.array([a]), "brake", 1)[0]
        _, _, term, trunc, _ = env.step(np.array([x], dtype=np.float32))
        assert ego.speed == pytest.approx(pred[-1], abs=1e-9)
        if term or trunc:
            break


def test_plans_feasible_matches_a_plain_loop():
    """The vectorised feasibility test equals an instant-by-instant loop (random cases)."""
    rng = np.random.default_rng(11)
    h = 1 / 15
    for _ in range(60):
        P, K, B = 3, 90, 6
        speeds = np.cumsum(rng.uniform(-0.2, 0.3, (P, K)), axis=1).clip(0, 9) + rng.uniform(0, 3)
        boxes = np.sort(rng.uniform(0, 40, (B, 2)), axis=1)
        boxes = np.column_stack([boxes, np.zeros((B, 2)), np.zeros(B)])
        t_in = rng.uniform(0, 6, B)
        t_out = t_in + np.where(rng.random(B) < 0.3, np.inf, rng.uniform(0, 4, B))
        ok, _ = plans_feasible(1.0, speeds, 0.0, h, boxes, t_in, t_out, (1.0, 1.0), np.zeros(P))
        lo, hi = plan_positions(1.0, speeds, 0.0, h, (1.0, 1.0))
        for p in range(P):
            bad = False
            for k in range(K):
                t = (k + 1) * h
                for b in range(B):
                    if hi[p, k] >= boxes[b, 0] and lo[p, k] <= boxes[b, 1] and t_in[b] <= t <= t_out[b]:
                        bad = True
            for b in range(B):  # after the horizon the plan rests at its last position
                if t_out[b] > K * h and hi[p, -1] >= boxes[b, 0] and lo[p, -1] <= boxes[b, 1]:
                    bad = True
            assert ok[p] == (not bad)


def _dense_plans_feasible(v0, speeds, s0, h, boxes, t_in, t_out, rho, tail, eps=0.0, owner=None):
    """The instant-by-instant form of plans_feasible (every instant against every box and window)."""
    from hmhs.tolerances import TIME_ATOL

    P, K = speeds.shape
    B = boxes.shape[0]
    if B == 0:
        return np.ones(P, dtype=bool), np.full(P, np.inf)
    lo, hi = plan_positions(v0, speeds, s0, h, rho, eps)
    t = h * np.arange(1, K + 1)
    # Time comparisons on the unsafe side of the tolerance policy: an instant within TIME_ATOL of
    # a window counts as inside it.
    in_win = (t[:, None] >= t_in[None, :] - TIME_ATOL) & (t[:, None] <= t_out[None, :] + TIME_ATOL)
    in_box = (hi[:, :, None] >= boxes[None, None, :, 0]) & (lo[:, :, None] <= boxes[None, None, :, 1])
    conflict = np.any(in_box & in_win[None], axis=1)  # (P, B)
    # after the horizon: the ego lies in [lo_K, hi_K + tail] (or [lo_K, inf))
    late = t_out > t[-1] + TIME_ATOL
    end_hi = hi[:, -1] + (np.inf if tail is None else rho[1] * tail)
    conflict |= (
        (end_hi[:, None] >= boxes[None, :, 0]) & (lo[:, -1][:, None] <= boxes[None, :, 1]) & late[None, :]
    )
    touched = in_box.any(axis=1)  # (P, B)
    first = t[np.argmax(in_box, axis=1)]
    last = t[K - 1 - np.argmax(in_box[:, ::-1], axis=1)]
    counts = np.ones((P, B), dtype=bool)
    shared = boxes[:, 4] > 0.5
    if owner is not None and shared.any():
        # passed: the plan leaves the merge zone before the agent's window opens; a zone the ego is
        # in now but at no later instant is left within the first substep (t = 0 < t_in)
        now_in = (s0 >= boxes[None, :, 0]) & (t_in[None, :] > TIME_ATOL)
        gone = ~touched & ((s0 > boxes[None, :, 1]) | now_in)
        passed = np.isfinite(t_in)[None, :] & ((touched & (last < t_in[None, :] - TIME_ATOL)) | gone)
        for g in np.unique(owner[shared]):
            merge = (owner == g) & ~shared
            before = passed[:, merge].all(axis=1) if merge.any() else np.zeros(P, dtype=bool)
            counts[:, (owner == g) & shared] = ~before[:, None]
    ok = ~np.any(conflict & counts, axis=1)
    gap = np.maximum(t_in[None, :] - last, first - t_out[None, :])
    slack = np.where(touched & counts, gap, np.inf).min(axis=1)
    return ok, slack


def test_plans_feasible_equals_the_dense_form_and_pruning_is_exact():
    """The bisection form of plans_feasible gives the same verdicts and slacks as testing every
    instant (random plans, boxes with shared zones and owners, empty and open windows), and
    dropping empty or duplicate windows (shield._relevant) changes neither."""
    from hmhs.integrations.gymnasium.shield import _relevant

    rng = np.random.default_rng(5)
    h = 1 / 15
    for _ in range(80):
        P, K, B = 6, 60, 14
        speeds = np.cumsum(rng.uniform(-0.3, 0.3, (P, K)), axis=1).clip(0, 9) + rng.uniform(0, 3)
        e = np.sort(rng.uniform(0, 40, (B, 2)), axis=1)
        a = np.sort(rng.uniform(0, 40, (B, 2)), axis=1)
        shared = (rng.random(B) < 0.3).astype(float)
        boxes = np.column_stack([e, a, shared])
        t_in = np.where(rng.random(B) < 0.25, np.inf, rng.uniform(0, 5, B))
        length = np.where(rng.random(B) < 0.3, np.inf, rng.uniform(0, 4, B))
        t_out = np.where(np.isinf(t_in), -np.inf, t_in + length)
        owner = rng.integers(0, 4, B)
        if rng.random() < 0.5:  # duplicate zones with the same windows (one route's entry lane)
            for x in (boxes, t_in, t_out):
                x[B // 2:] = x[: B - B // 2]
        tail = rng.uniform(0, 5, P)
        args = (1.0, speeds, rng.uniform(0, 5), h)
        ok, slack = plans_feasible(*args, boxes, t_in, t_out, (0.95, 1.08), tail, 0.2, owner)
        ok_d, slack_d = _dense_plans_feasible(*args, boxes, t_in, t_out, (0.95, 1.08), tail, 0.2, owner)
        assert np.array_equal(ok, ok_d) and np.array_equal(slack, slack_d)
        ok_r, slack_r = plans_feasible(*args, *_relevant(boxes, t_in, t_out, owner)[:3], (0.95, 1.08), tail,
                                       0.2, _relevant(boxes, t_in, t_out, owner)[3])
        assert np.array_equal(ok, ok_r) and np.array_equal(slack, slack_r)


def test_conflict_boxes_cover_every_overlapping_pair():
    """Dense random (s_ego, s_agent) pairs whose widened footprints overlap lie in a box."""
    env = _env()
    env.reset(seed=0)
    net = env.unwrapped.road.network
    ego = Path.from_route(net, [("o0", "ir0", 0), ("ir0", "il1", 0), ("il1", "o1", 0)])
    m = ZoneMargins()
    rng = np.random.default_rng(5)
    for route in (
        [("o2", "ir2", 0), ("ir2", "il0", 0), ("il0", "o0", 0)],
        [("o3", "ir3", 0), ("ir3", "il1", 0), ("il1", "o1", 0)],
        [("o1", "ir1", 0), ("ir1", "il3", 0), ("il3", "o3", 0)],
    ):
        ag = Path.from_route(net, route)
        boxes = conflict_boxes(ego, ag, m)
        assert boxes.shape[0] > 0
        se = rng.uniform(80, 140, 20000)
        sa = rng.uniform(80, 140, 20000)
        xe, he, _ = ego.sample(se)
        xa, ha, _ = ag.sample(sa)
        le, re = m.ext_lat(ego, se)
        la, ra = m.ext_lat(ag, sa)
        ne = np.stack([-np.sin(he), np.cos(he)], -1)
        na = np.stack([-np.sin(ha), np.cos(ha)], -1)
        hit = _overlap(
            xe + ne * ((le - re) / 2)[:, None],
            he,
            2.5 + m.ext_long,
            1 + (le + re) / 2,
            xa + na * ((la - ra) / 2)[:, None],
            ha,
            2.5 + m.ext_long,
            1 + (la + ra) / 2,
        )
        covered = np.zeros(se.size, dtype=bool)
        for b in boxes:
            covered |= (se >= b[0]) & (se <= b[1]) & (sa >= b[2]) & (sa <= b[3])
        assert hit.sum() > 50
        assert np.all(covered[hit])


def test_bad_settings_name_the_field():
    with pytest.raises(ModelError, match="margins.ext_far"):
        ZoneMargins(ext_far=-1)
    with pytest.raises(ConfigError, match="rho_ego"):
        ShieldSettings(rho_ego=(1.1, 1.2))
    env = _env(action={"type": "DiscreteMetaAction", "longitudinal": True, "lateral": True})
    with pytest.raises(ConfigError, match="env.action"):
        SafetyShield(env).reset(seed=0)


@pytest.mark.parametrize("policy", ["aggressive", "random"])
def test_shield_on_real_episodes(policy):
    """A few short shielded episodes: no crash against a modelled vehicle, info carries the
    verdict, estimates and margin; every admissible step leaves an admissible next step unless the
    monitor flagged the model or a new vehicle appeared (recursive feasibility)."""
    from hmhs.app.shield import run_episode

    env = SafetyShield(_env())
    # seeds 3 and 4: the aggressive policy crashes there without the shield (next test)
    for seed in (3, 4) if policy == "aggressive" else (0,):
        print("policy", policy, "seed", seed)
        r = run_episode(env, policy, seed)
        assert not r["crashed"] or all(c.startswith("not modelled") for c in r["crash"].split("|")), r[
            "crash"
        ]
        assert r["steps"] >= 1
    _, info = env.reset(seed=5)
    _, _, _, _, info = env.step(2)
    sh = info["shield"]
    assert set(sh) >= {"overridden", "desired", "applied", "admissible", "margin", "agents", "violations"}
    assert all("estimate" in a and "band" in a for a in sh["agents"].values())


def test_shield_off_lets_the_aggressive_policy_crash():
    """Negative control: the same aggressive policy without enforcement crashes in some of these
    episodes, and the observing shield classifies the partner (seeds printed)."""
    from hmhs.app.shield import run_episode

    env = SafetyShield(_env(), enforce=False)
    crashes = []
    for seed in (3, 4):
        r = run_episode(env, "aggressive", seed)
        print("seed", seed, r["crashed"], r["crash"])
        if r["crashed"]:
            crashes.append(r["crash"])
    assert len(crashes) == 2
    assert all(c == "modelled: shield off" for c in crashes)


def test_continuous_actions_are_filtered():
    env = SafetyShield(
        _env(action={"type": "ContinuousAction", "longitudinal": True, "lateral": False}, destination="o2")
    )
    env.reset(seed=2)
    for _ in range(4):
        _, _, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        sh = info["shield"]
        assert -1.0 <= float(np.ravel(sh["applied"])[0]) <= 1.0
        if term or trunc:
            break


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--episodes", "0"], "episodes"),
        (["--chunk-size", "0"], "chunk_size"),
        (["--workers", "-1"], "--workers"),
        (["--out", "/proc/hmhs-shield"], "--out"),
        (["--variants", "none,bogus"], "--variants"),
        (["--variants", "oracle,oracle"], "--variants"),
        (["--env", "highway-v0"], "--env"),
    ],
)
def test_shield_evaluate_bad_input_one_line_exit_2(args, field, tmp_path):
    """Bad arguments: one line naming the field, exit 2, before any episode runs."""
    from typer.testing import CliRunner

    from hmhs.cli import app

    base = {"--out": str(tmp_path / "o"), "--episodes": "1"}
    for k, v in zip(args[::2], args[1::2], strict=True):
        base[k] = v
    argv = ["shield", "evaluate", "--no-render", "--no-progress"] + [x for kv in base.items() for x in kv]
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and field in lines[0], res.output
    assert not (tmp_path / "o" / "chunks").exists() or field == "--out"


def test_metrics_count_crash_classes_and_costs():
    """metrics() on hand-made rows: crash classes, modelled counts, intervals, paired differences."""
    from hmhs.app.shield import metrics

    def row(policy, variant, k, crashed=False, crash="", arrived=False, ttg=np.nan, reward=1.0, ovr=0):
        return {"policy": policy, "variant": variant, "shield": variant != "none", "episode": k,
                "crashed": crashed, "crash": crash, "arrived": arrived, "time_to_goal": ttg,
                "reward": reward, "steps": 10, "overrides": ovr, "no_admissible": 0, "violations": 0,
                "env_seconds": 1.0, "shield_seconds": 0.1}

    rows = []
    for k in range(4):
        rows += [row("random", "none", k, crashed=k == 0, crash="modelled: shield off" if k == 0 else "",
                     arrived=k > 0, ttg=9.0, reward=2.0),
                 row("random", "estimator", k, arrived=k > 1, ttg=11.0, reward=1.0, ovr=5),
                 row("aggressive", "none", k, crashed=True, crash="not modelled: follower", reward=0.0),
                 row("aggressive", "estimator", k, crashed=k == 3, crash="model violation" if k == 3 else "",
                     ovr=10)]
    m = metrics(rows, ("none", "estimator"))
    assert m["random/none"]["crashes_modelled"] == 1 and m["random/none"]["crash_rate"] == 0.25
    lo, hi = m["random/none"]["crash_rate_ci95"]
    assert 0 < lo < 0.25 < hi < 1
    assert m["aggressive/none"]["crashes_not_modelled"] == 4 and m["aggressive/none"]["crashes_modelled"] == 0
    assert m["aggressive/estimator"]["crash_classes"] == {"model violation": 1}
    assert m["random/estimator"]["override_rate"] == 0.5
    assert m["random/none"]["crash_free_arrivals"] == 3
    c = m["random/estimator-vs-none"]
    assert c["time_to_goal_difference_mean"] == 2.0 and c["episodes_both_arrived"] == 2
    assert c["reward_difference"]["mean_difference"] == -1.0
    assert c["arrival_difference"]["mean_difference"] == -0.25
    assert "random/oracle-vs-estimator" not in m  # the oracle did not run


def test_spawn_model_bounds_sampled_spawns():
    """The spawn model's constants against the environment's own _spawn_vehicle: 3000 spawns
    (seed printed) have mean/std of position and speed as the model states (5 + N, 8 + N), fit
    the 5-sigma bounds, lie on the model's lanes and get one of its routes."""
    from hmhs.integrations.gymnasium.calibration import spawn_model

    seed = 1313
    print("seed", seed)
    env = _env()
    env.reset(seed=seed)
    u = env.unwrapped
    model = spawn_model(env)
    assert model.s_max == 10.0 and model.v_max == 13.0 and model.band.vmax == 13.0
    routes = {tuple(r[:2] for r in route) for route in model.routes}
    ego = u.vehicle
    s, v = [], []
    for _ in range(3000):
        u.road.vehicles = [ego]
        veh = u._spawn_vehicle(spawn_probability=1.0)
        if veh is None:  # rejected: too close to the ego
            continue
        s.append(veh.lane.local_coordinates(veh.position)[0])
        v.append(veh.speed)
        assert model.contains(veh.lane_index, s[-1], v[-1])
        assert tuple(r[:2] for r in veh.route) in routes
    s, v = np.array(s), np.array(v)
    assert s.size > 2500
    assert abs(s.mean() - 5.0) < 0.1 and abs(s.std() - 1.0) < 0.1
    assert abs(v.mean() - 8.0) < 0.1 and abs(v.std() - 1.0) < 0.1


def rule_speeds(model, v0, t0, first, go, H):
    """The plan "``first``, then FASTER for ``go`` periods, then SLOWER", period by period with the
    model's own target and period rules (the reference the plan kernels are tested against)."""
    v, target, out = v0, t0, []
    for p in range(H):
        act = first if p == 0 else ("FASTER" if p - 1 < go else "SLOWER")
        target = float(model._target(act, np.array(v), np.array(target)))
        seg = model._period(np.array(v), np.array(target))
        out += list(seg)
        v = float(seg[-1])
    return np.array(out)


def test_plan_speeds_are_the_rule_sequences():
    """plan_speeds row (a, m) equals period-by-period simulation of: a, FASTER x m, SLOWER (an
    independent loop over one-period calls), for m = 0 .. 5 and m = inf; likewise for the
    continuous ego."""
    model = MetaActionEgo((0.0, 4.5, 9.0), 0.6, 1 / 15, 15)
    H = 9
    m = np.array([0, 1, 2, 5, np.inf])
    for v0, t0 in ((9.0, 9.0), (3.2, 4.5), (0.0, 0.0)):
        sp = model.plan_speeds(v0, t0, model.actions, m, H)
        for i, a in enumerate(model.actions):
            for j, mj in enumerate(m):
                np.testing.assert_allclose(sp[i, j], rule_speeds(model, v0, t0, a, mj, H), rtol=0, atol=1e-12)
        np.testing.assert_allclose(sp[:, 0], model.speeds(v0, t0, model.actions, "SLOWER", H), atol=1e-12)
        np.testing.assert_allclose(sp[:, -1], model.speeds(v0, t0, model.actions, "FASTER", H), atol=1e-12)
    acc = AccelerationEgo(-5.0, 5.0, 10.0, 1 / 15, 15)
    first = np.array([-2.0, 0.0, 3.0])
    sp = acc.plan_speeds(4.0, first, np.array([0, np.inf]), H)
    np.testing.assert_allclose(sp[:, 0], acc.speeds(4.0, first, "brake", H), atol=1e-12)
    np.testing.assert_allclose(sp[:, 1], acc.speeds(4.0, first, "go", H), atol=1e-12)


def _place_ego(env, s, speed):
    """Empty road, ego moved to path coordinate ``s`` with ``speed`` (target speed kept)."""
    sh = env
    u = env.unwrapped
    ego = u.vehicle
    u.road.vehicles = [ego]
    path = sh._ego_path
    j = int(path.lane_of(np.array([s]))[0])
    lane = path.lanes[j]
    lon = s - path._starts[j]
    ego.position = np.array(lane.position(lon, 0.0))
    ego.heading = lane.heading_at(lon)
    ego.lane_index, ego.lane = path.lane_ids[j], lane
    ego.speed = speed
    ego.target_speed = speed
    sh._agents, sh._ego_hint = {}, 0
    sh._observe()


def _plan_ok(env):
    """Feasibility (candidates x plans m = 0 .. M, inf) at the shield's current state."""
    st = env.settings
    boxes, t_in, t_out, owner = env._windows()
    _, accs, _ = env.candidates(0)
    v0, sp, tails = env._plans(accs)
    C, F, K = sp.shape
    ok, _ = plans_feasible(v0, sp.reshape(C * F, K), env._ego_s, env._model.h, boxes, t_in, t_out,
                           st.rho_ego, tails.reshape(-1), st.eps_ego, owner)
    return ok.reshape(C, F)


def test_no_plan_stops_inside_a_zone_new_vehicles_can_reach():
    """An ego slowly crossing the junction on an empty road: every plan that brakes at once (and
    stops in the junction) is infeasible, since a vehicle may appear and reach the zone where it
    stops; going on is feasible. Without the spawn model braking is feasible. Before the junction
    braking is feasible."""
    env = SafetyShield(_env())
    env.reset(seed=0)
    _place_ego(env, 108.0, 3.0)  # on the left-turn arc (incoming lane 0-100 m)
    ok = _plan_ok(env)
    assert not ok[:, 0].any() and ok[:, -1].all()
    assert env.decide(0)[2]  # admissible
    boxes, t_in, t_out, _ = env._windows()
    assert boxes.shape[0] > 0 and np.isinf(t_out).all() and (t_in >= env.period).all()
    _place_ego(env, 60.0, 9.0)
    assert _plan_ok(env)[0, 0]
    off = SafetyShield(_env(), ShieldSettings(spawn_sigmas=None))
    off.reset(seed=0)
    _place_ego(off, 108.0, 3.0)
    assert _plan_ok(off)[:, 0].all()


def test_the_earlier_shielded_crash_is_prevented():
    """Seed 694877852, aggressive policy: the first version's plan family without the spawn model
    (go_periods=0, spawn_sigmas=None, routes read) stops in the junction and is hit there (by a vehicle that
    had been behind it and turned off); the shield with the spawn model neither stops there nor
    crashes, and always has an admissible action."""
    from hmhs.app.shield import run_episode

    seed = 694877852
    first = ShieldSettings(spawn_sigmas=None, go_periods=0, intent="oracle")  # it read routes
    old = run_episode(SafetyShield(_env(), first), "aggressive", seed)
    print("seed", seed, "old", old["crashed"], old["crash"])
    assert old["crashed"]
    new = run_episode(SafetyShield(_env()), "aggressive", seed)
    assert not new["crashed"] and new["no_admissible"] == 0


def test_a_vehicle_outside_the_spawn_model_is_flagged():
    """Monitor: a vehicle added mid-episode beyond the spawn point is reported as a violation."""
    from highway_env import utils

    env = SafetyShield(_env())
    env.reset(seed=1)
    u = env.unwrapped
    env.step(1)
    cls = utils.class_from_path(u.config["other_vehicles_type"])
    veh = cls.make_on_lane(u.road, ("o2", "ir2", 0), longitudinal=40.0, speed=8.0)
    veh.plan_route_to("o0")
    u.road.vehicles.append(veh)
    env._observe()
    _, _, _, _, info = env.step(1)
    what = [w for v in info["shield"]["violations"] for w in v["what"]]
    assert any("outside the spawn model" in w for w in what), what


def test_a_driver_reversing_out_of_its_lane_in_the_crash_step_is_classified():
    """intersection-v2, estimator shield, random policy, seed 1657245567 (episode 568 of the
    1000-episode evaluation in docs/rss.md): a driver leaving the junction brakes to a negative
    speed, reverses 1.7 m and, steering in reverse, swings 0.55 rad towards the ego's lane within
    the crash period. The crash is not `unexplained`: the monitor's record of that step names the
    footprint; no violation is recorded before it."""
    from hmhs.app.shield import run_episode

    env = SafetyShield(_env("intersection-v2"))
    r = run_episode(env, "random", 1657245567)
    assert r["crashed"] and r["steps"] == 6
    assert r["crash"] == "model violation in the crash step", r["crash"]
    (cls, detail), = env.classify_crash()
    assert cls == r["crash"] and "footprint" in detail and "right of its lane" in detail


def test_shield_evaluate_runs_to_the_end_and_resumes(tmp_path):
    """The command end to end on the real environment (1 episode per variant): metrics.json,
    summary.md, episodes.jsonl and provenance "complete"; a rerun on the same folder resumes
    from the stored chunk and gives the same metrics. (The final write once imported a module
    that had moved, so every evaluation stopped after its last chunk.)"""
    from typer.testing import CliRunner

    from hmhs.cli import app

    out = tmp_path / "ev"
    argv = ["shield", "evaluate", "--episodes", "2", "--chunk-size", "2", "--workers", "0",
            "--seed", "5", "--no-render", "--no-progress", "--out", str(out), "--variants", "none,estimator"]
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    table = (out / "summary.md").read_text()
    # the shield off only observes: its rate is labelled as what it would have overridden
    assert "| random | none |" in table and "0 (would: " in table and "only observes" in table
    assert "| random | estimator - none |" in table
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 8
    assert (out / "variants.png").stat().st_size > 0
    assert json.loads((out / "provenance.json").read_text())["status"] == "complete"
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 0, res.output
    m2 = json.loads((out / "metrics.json").read_text())
    drop = ("wall_seconds", "load_average_start_end", "figures")
    assert {k: v for k, v in m.items() if k not in drop} == {k: v for k, v in m2.items()
                                                             if k not in drop}


def test_default_environment_is_not_out_of_date(tmp_path):
    """highway-env warns on every ``intersection-v0`` that it is out of date; the shield's default
    (``hmhs shield evaluate`` and the documented ``SafetyShield`` use) is ``intersection-v2``, so a
    user sees no such line. The v0 control shows the check would see the warning."""
    import inspect

    from hmhs.cli import shield_evaluate

    assert inspect.signature(shield_evaluate).parameters["env_id"].default.default == "intersection-v2"

    def out_of_date(env_id: str) -> list[str]:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            env = SafetyShield(gym.make(env_id))
            env.reset(seed=0)
            env.close()
        return [str(w.message) for w in seen if "out of date" in str(w.message)]

    assert out_of_date("intersection-v2") == []
    assert out_of_date("intersection-v0"), "the control must see highway-env's warning"


# ------------------------------------------------------------------ ablations (docs/gymnasium.md)
@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_band_scale_outside_the_unit_interval_names_the_field(value):
    with pytest.raises(ConfigError, match="band_scale"):
        ShieldSettings(band_scale=value)


def test_narrowed_bands_give_windows_inside_the_model_windows():
    """``band_scale`` k < 1 (with eps scaled by k, as the shield does): every window lies inside
    the window of the model's band (opens no earlier, closes no later), and for some agents
    strictly (random agents; seed printed)."""
    seed = 2212
    print("seed", seed)
    rng = np.random.default_rng(seed)
    n = 500
    s0 = rng.uniform(-40, 10, n)
    vmax = rng.uniform(5, 12, n)
    v0 = rng.uniform(0, 1, n) * vmax
    alo = rng.uniform(0, 20, n)
    ahi = alo + rng.uniform(0.5, 10, n)
    a_lo, a_hi, rho, eps = -6.0, 6.0, (0.95, 1.12), 0.5
    t_in, t_out = agent_windows(s0, v0, vmax, a_lo, a_hi, alo, ahi, rho, eps)
    for k in (0.5, 1 / 6, 0.0):
        t_in_k, t_out_k = agent_windows(s0, v0, vmax, k * a_lo, k * a_hi, alo, ahi, rho, k * eps)
        reach = np.isfinite(t_in_k)
        assert np.all(t_in_k >= t_in - 1e-9)
        assert np.all(t_out_k[reach] <= t_out[reach] + 1e-9)
        assert np.any(t_in_k > t_in + 1e-3) and np.any(t_out_k[reach] < t_out[reach] - 1e-3)


def test_the_one_step_check_admits_every_plan_the_full_check_admits():
    """``after_horizon=False`` on a plan's first period admits a superset of what the full plan
    check admits, and is strictly weaker on some cases (the ablation removes something)."""
    rng = np.random.default_rng(23)
    h, n = 1 / 15, 15
    weaker = 0
    for _ in range(200):
        P, K, B = 4, 60, 6
        speeds = np.cumsum(rng.uniform(-0.3, 0.3, (P, K)), axis=1).clip(0, 9) + rng.uniform(0, 3)
        boxes = np.column_stack([np.sort(rng.uniform(0, 30, (B, 2)), axis=1), np.zeros((B, 3))])
        t_in = rng.uniform(0, 5, B)
        t_out = t_in + np.where(rng.random(B) < 0.3, np.inf, rng.uniform(0, 4, B))
        tail = rng.uniform(0, 5, P)
        ok, _ = plans_feasible(1.0, speeds, 0.0, h, boxes, t_in, t_out, (0.95, 1.08), tail, 0.2)
        ok1, _ = plans_feasible(1.0, speeds[:, :n], 0.0, h, boxes, t_in, t_out, (0.95, 1.08), tail, 0.2,
                                after_horizon=False)
        assert np.all(ok1[ok])
        weaker += int(np.sum(ok1 & ~ok))
    assert weaker > 0


def test_one_step_shield_overrides_only_where_the_plan_shield_does():
    """On real v2 steps, the one-step ablation keeps every action the plan shield keeps
    (decisions on the same state, for each of SLOWER, IDLE, FASTER; oracle intent), and keeps
    some that the plan shield overrides."""
    import dataclasses

    env = SafetyShield(_env("intersection-v2"), ShieldSettings(intent="oracle"))
    full = env.settings
    one = dataclasses.replace(full, one_step=True)
    env.reset(seed=3)
    kept = only_one = 0
    for _ in range(40):
        for action in (0, 1, 2):
            env.settings = one
            _, over_one, _, _ = env.decide(action)
            env.settings = full
            _, over_full, _, _ = env.decide(action)
            assert over_full or not over_one, action
            kept += int(not over_full)
            only_one += int(over_full and not over_one)
        _, _, terminated, truncated, _ = env.step(2)  # FASTER (the shield filters it)
        if terminated or truncated:
            break
    print("kept by both", kept, "kept by one-step only", only_one)
    assert kept > 0 and only_one > 0
