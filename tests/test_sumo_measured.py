"""The SUMO supervisor under measurement errors and delays (issue 12, item 3), on the real engine.

Skips on a developer machine without libsumo; fails in CI (HMHS_REQUIRE_EXTRAS=1).
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("libsumo", extra="sumo")

from hmhs.errors import ConfigError  # noqa: E402
from hmhs.integrations.sumo import measured  # noqa: E402
from hmhs.integrations.sumo.campaign import (  # noqa: E402
    SumoCampaignSpec,
    campaign_metrics,
    chunk_episodes,
    run_chunk,
)
from hmhs.integrations.sumo.episode import SumoSession  # noqa: E402
from hmhs.integrations.sumo.supervision import (  # noqa: E402
    STOP_GUARD,
    _keep_clear_windows,
    fourway_setup,
    guarded_decision,
    stop_overshoot,
    violations,
)
from hmhs.measurement import ErrorSetting, MeasurementModel  # noqa: E402
from tests.test_sumo_supervision import SPEC  # noqa: E402  (the episode of ``hmhs sumo run``)

NOISE = ErrorSetting(MeasurementModel(0.25, 0.05), policy="random")


@pytest.fixture(scope="module")
def setup():
    return fourway_setup(0.1)


@pytest.fixture(scope="module")
def session(setup):
    return SumoSession(dt=setup.dt, zones_end=setup.zones_end)


class _Recorder:
    """A controller that records the consistent box and ``[Δlo, Δhi]`` of every step."""

    def __init__(self, inner):
        self.inner = inner

    def reset(self):
        self.inner.reset()
        self.boxes, self.deltas, self.anchors = [], [], []

    def step(self, x, u_desired):
        r = self.inner.step(x, u_desired)
        self.boxes.append(self.inner.box)
        self.deltas.append((r.delta_lo, r.delta))
        self.anchors.append(self.inner.anchor)
        return r


def _model_dp(v, u, dt):
    """The model's ego displacement in one step (stops at ``v² / (2|u|)``)."""
    return v * dt + 0.5 * u * dt * dt if v + u * dt >= 0 else v * v / (2.0 * -u)


def test_overshoot_interval_bounds_every_speed_and_is_tight():
    rng = np.random.default_rng(1)
    dt = 0.1
    for _ in range(3000):
        u = rng.uniform(-6.0, 2.5)
        v_lo, v_hi = np.sort(rng.uniform(0.0, 1.0, 2) * rng.choice([0.05, 1.0]))
        lo, hi = measured.overshoot_interval(v_lo, v_hi, u, dt)
        v = rng.uniform(v_lo, v_hi, 200)
        inc = np.where(v < -u * dt, v * dt / 2 - v * v / (2 * -u), 0.0) if u < 0 else np.zeros_like(v)
        assert np.all(inc >= lo - 1e-15) and np.all(inc <= hi + 1e-15)
        assert 0.0 <= lo <= hi <= stop_overshoot(min(u, 0.0), dt) + 1e-15
        # tight: both ends are attained by speeds of the interval
        ends = [measured.overshoot_interval(w, w, u, dt)[0] for w in (v_lo, v_hi)]
        assert lo == min(ends)
        peak = min(max(-u * dt / 2, v_lo), v_hi) if u < 0 else v_lo
        assert hi == measured.overshoot_interval(peak, peak, u, dt)[1]


def test_delta_relative_to_the_anchor_contains_the_true_offset(setup):
    """``delta(j)``: SUMO's ego minus the model's at step ``j`` in the coordinates anchored at
    step ``a`` (before ``a``: minus the overshoots from ``j`` to ``a``), for random overshoot
    bounds, true overshoots inside them and anchors."""
    ctl = measured.controller(setup, "hmhs", NOISE)
    rng = np.random.default_rng(2)
    for _ in range(300):
        n = int(rng.integers(1, 30))
        lo = rng.uniform(0.0, 0.004, n) * (rng.random(n) < 0.3)
        hi = lo + rng.uniform(0.0, 0.004, n) * (rng.random(n) < 0.5)
        true = lo + rng.random(n) * (hi - lo)
        ctl._cum = [(0.0, 0.0), *zip(np.cumsum(lo), np.cumsum(hi), strict=True)]
        ctl.anchor = a = int(rng.integers(0, n + 1))
        d = np.concatenate([[0.0], np.cumsum(true)])
        for j in range(n + 1):
            dlo, dhi = ctl.delta(j)
            assert dlo - 1e-15 <= d[j] - d[a] <= dhi + 1e-15
    ctl.reset()


def test_box_decision_of_a_point_is_fallback_controllers_decision(setup):
    """For a point box the kernel is FallbackController's (keep-clear windows, stop guard), bit
    for bit, on random states and estimates of the four-way scene."""
    sup = setup.scene.supervisor()
    k = sup.kernel_arrays()
    nz = len(sup.zones)
    init_rows = sup.estimate_index(setup.scene.initial_estimate)
    init_bounds = sup.accel_rows(init_rows)
    rng = np.random.default_rng(3)
    hits = overridden = 0
    for _ in range(3000):
        x = np.empty(8)
        x[0::2] = rng.uniform(150.0, 215.0, 4)
        x[1::2] = rng.uniform(0.0, 1.0, 4) * [15.0, 15.0, 15.0, 8.0]
        x[1::2][rng.random(4) < 0.2] = 0.0
        rows = rng.integers(0, k["acc"].shape[1], 3)
        ud = float(rng.uniform(-6.0, 2.5))
        t_in, t_out, t_in0, t_out0 = (np.empty(nz) for _ in range(4))
        hit = _keep_clear_windows(k["agents"], k["zone_agent"], k["zones"], k["acc"], rows, init_rows, x,
                                  setup.scene.horizon, True, t_in, t_out, t_in0, t_out0)
        scratch = (np.empty(nz, dtype=np.bool_), *(np.empty(nz, dtype=np.int64) for _ in range(3)))
        want = guarded_decision(k["e"], k["tol"], k["zones"], t_in, t_out, x[0], x[1], x[0], x[1], ud,
                                 0.1, k["kind"], k["horizon_steps"], k["resolution"], *scratch,
                                 STOP_GUARD)
        bounds = sup.accel_rows(rows)
        got = measured._box_decision(
            k["e"], k["tol"], k["agents"], k["zone_agent"], k["zones"], bounds, init_bounds, x, x,
            setup.scene.horizon, True, ud, 0.1, k["kind"], k["horizon_steps"], k["resolution"],
            STOP_GUARD, *(np.empty(nz) for _ in range(4)), *scratch)
        assert got[:4] == tuple(want) and got[4] == hit
        hits += hit
        overridden += want[1]
    assert hits > 100 and overridden > 100  # the keep-clear windows and overrides were exercised


def test_box_decision_is_admissible_from_every_state_of_the_box(setup):
    """An input the box decision returns with a nonnegative margin passes, unchanged, the point
    decision of every sampled state of the box (corners and interior points; keep-clear off:
    with it the box and a point may hold different keep-clear windows, which are a policy, not
    the foe's window)."""
    sup = setup.scene.supervisor()
    k = sup.kernel_arrays()
    nz = len(sup.zones)
    init_bounds = sup.accel_rows(sup.estimate_index(setup.scene.initial_estimate))
    vmax = np.array([25.0, *(a.vmax for a in sup.agents)])
    rng = np.random.default_rng(5)

    def decide(lo, hi, bounds, ud):
        scratch = (np.empty(nz, dtype=np.bool_), *(np.empty(nz, dtype=np.int64) for _ in range(3)))
        return measured._box_decision(
            k["e"], k["tol"], k["agents"], k["zone_agent"], k["zones"], bounds, init_bounds, lo, hi,
            setup.scene.horizon, False, ud, 0.1, k["kind"], k["horizon_steps"], k["resolution"],
            STOP_GUARD, *(np.empty(nz) for _ in range(4)), *scratch)

    tested = overridden = 0
    for _ in range(3000):
        c = np.empty(8)
        c[0::2] = rng.uniform(175.0, 198.0, 4)  # near the zones: conflicts (overrides) are common
        c[1::2] = rng.uniform(0.0, 1.0, 4) * [15.0, 15.0, 15.0, 8.0]
        w = np.empty(8)
        w[0::2], w[1::2] = rng.uniform(0.0, 1.0, 4), rng.uniform(0.0, 0.3, 4)
        lo, hi = c - w, c + w
        lo[1::2], hi[1::2] = np.clip(lo[1::2], 0.0, vmax), np.clip(hi[1::2], 0.0, vmax)
        bounds = sup.accel_rows(rng.integers(0, k["acc"].shape[1], 3))
        ud = 2.5 if rng.random() < 0.5 else float(rng.uniform(-6.0, 2.5))
        u, o, m, _, _ = decide(lo, hi, bounds, ud)
        if not m >= 0.0:
            continue
        overridden += o
        corners = np.where(rng.integers(0, 2, (16, 8)) == 1, hi, lo)
        inner = lo + rng.random((8, 8)) * (hi - lo)
        for x in (*corners, *inner, lo, hi):
            up, op, _, _, _ = decide(x, x, bounds, u)
            assert up == u and not op
            tested += 1
    assert tested > 2000 and overridden > 50


def test_zero_errors_decide_as_fallback_controller(setup, session):
    """With a zero error model the measured controller decides as FallbackController: the same
    overrides, inputs equal up to rounding (the filter keeps the propagated point where the
    reading differs from it by rounding, and FallbackController's Δ carries SUMO's rounding,
    ~3e-14 m), the same outcome."""
    a = session.run(SPEC, setup.controller("hmhs"), setup.driver)
    zero = ErrorSetting(MeasurementModel(0.0, 0.0), policy=None)
    b = session.run(SPEC, measured.controller(setup, "hmhs", zero), setup.driver,
                    measure=measured.sensor(zero, setup, 0))
    assert len(a.u) == len(b.u) and a.collision is None and b.collision is None
    assert a.crossing_time == b.crossing_time
    assert np.array_equal(a.overridden, b.overridden) and a.overridden.sum() > 5
    assert np.max(np.abs(a.u - b.u)) < 1e-9
    assert a.estimate == b.estimate
    assert [list(e["flags"]) for e in a.extra] == [list(e["flags"]) for e in b.extra]


def test_zero_errors_campaign_chunk_matches_the_exact_one():
    """A chunk of campaign episodes (seed of docs/sumo.md) with a zero error model: per episode
    the same collisions, crossings, overrides, flags, captures, model violations and largest Δ
    as with exact readings (500 such episodes were compared, docs/sumo.md; inputs at rest may
    differ: holding applies 0 where FallbackController may brake, both leave the ego at rest)."""
    base = dict(episodes=10, seed=20261216, chunk_size=10, duration=20.0, supervisors=("hmhs", "unaware"))
    exact = run_chunk(SumoCampaignSpec(**base), 0)["results"]
    zero = run_chunk(SumoCampaignSpec(**base, measurement=ErrorSetting(MeasurementModel(0.0, 0.0))),
                     0)["results"]
    for name in ("hmhs", "unaware"):
        for key in ("collision", "crossed", "override_steps", "steps", "flagged", "captured_steps",
                    "violation_steps", "gap_exceeded_steps"):
            assert np.array_equal(exact[name][key], zero[name][key]), (name, key)
        assert np.allclose(exact[name]["delta_max"], zero[name]["delta_max"], atol=1e-9)
        assert np.array_equal(np.isnan(exact[name]["crossing_time"]), np.isnan(zero[name]["crossing_time"]))
    assert exact["hmhs"]["override_steps"].sum() > 20


@pytest.mark.parametrize("setting", [
    ErrorSetting(MeasurementModel(0.25, 0.05), policy="random", seed=3),
    ErrorSetting(MeasurementModel(0.25, 0.05), policy="bias", seed=4),
    ErrorSetting(MeasurementModel(0.25, 0.05, 0.2, 0.1), policy="random", seed=5),
    ErrorSetting(MeasurementModel(0.5, 0.1, 0.0, 0.2), policy="adversarial", seed=6),
], ids=["random", "bias", "delays", "adversarial"])
def test_true_state_lies_in_the_box_at_every_step(setup, session, setting):
    """SUMO's state (the ego in the model's coordinates: minus the true Δ since the anchor,
    measured from SUMO's exact displacements) lies in the consistent box at every step, and the
    true Δ in [Δlo, Δhi]: the ego always, each foe while it is in the network and has not left
    the bounds used for it (after an undetected model violation the box may lose it: outside
    the claim)."""
    eps = chunk_episodes(SumoCampaignSpec(episodes=6, seed=11, chunk_size=6, duration=20), 0)
    checked = stopped = flagged = reanchored = 0
    for i, ep in enumerate(eps):
        for kind in ("hmhs", "unaware"):
            c = _Recorder(measured.controller(setup, kind, setting))
            r = session.run(ep, c, setup.driver, measure=measured.sensor(setting, setup, 100 + i))
            assert not c.inner.ego_inconsistent
            x, d = r.x, np.zeros(len(c.boxes) + 1)  # true Δ since step 0
            viol = violations(r, setup)["mask"]
            ok = np.ones(3, dtype=bool)
            for k, (lo, hi) in enumerate(c.boxes):
                xt = x[k].copy()
                rel = d[k] - d[c.anchors[k]]
                xt[0] -= rel
                dlo, dhi = c.deltas[k]
                assert dlo - 1e-12 <= rel <= dhi + 1e-12
                assert lo[0] - 1e-9 <= xt[0] <= hi[0] + 1e-9 and lo[1] - 1e-9 <= xt[1] <= hi[1] + 1e-9
                if k:
                    ok &= ~viol[k - 1]
                ok &= r.present[k]
                for j in np.flatnonzero(ok):
                    s = slice(2 + 2 * j, 4 + 2 * j)
                    assert np.all(lo[s] - 1e-9 <= xt[s]) and np.all(xt[s] <= hi[s] + 1e-9), (i, kind, k, j)
                    checked += 1
                inc = (x[k + 1, 0] - x[k, 0]) - _model_dp(x[k, 1], r.u[k], 0.1)
                stopped += inc > 1e-6
                d[k + 1] = d[k] + inc
            # no false alarm: a foe is flagged only after it left the bounds used for it
            flags = np.array([e["flags"] for e in r.extra])
            for j in np.flatnonzero(flags.any(axis=0)):
                first = int(np.argmax(flags[:, j]))
                assert viol[:first, j].any(), (i, kind, j, first)
                flagged += 1
            reanchored += c.inner.reanchored
    assert checked > 2000 and flagged > 0
    if setting.policy == "random":
        assert stopped > 0 and reanchored > 0  # the stop overshoot and re-anchoring were exercised


def test_noise_is_safe_and_ignoring_it_is_not(setup, session):
    """The shipped episode with 25 cm / 0.05 m/s random errors: the measured supervisor crosses
    without collision; the same FallbackController that is safe on exact readings, fed the noisy
    readings as the state, collides with the driver who ignores the right of way (seeded)."""
    seed = measured.episode_error_seed(NOISE, SPEC.seed)
    runs = {kind: session.run(SPEC, measured.controller(setup, kind, NOISE), setup.driver,
                              measure=measured.sensor(NOISE, setup, seed))
            for kind in ("hmhs", "hmhs-ignore-errors")}
    assert runs["hmhs"].collision is None and runs["hmhs"].crossing_time is not None
    assert runs["hmhs-ignore-errors"].collision is not None
    assert runs["hmhs-ignore-errors"].collision["with"] == "foe1"
    assert session.run(SPEC, setup.controller("hmhs"), setup.driver).collision is None


def test_campaign_chunk_with_errors(setup):
    spec = SumoCampaignSpec(episodes=8, seed=3, chunk_size=8, duration=15.0,
                            supervisors=measured.MEASURED_SUPERVISORS,
                            measurement=ErrorSetting(MeasurementModel(0.25, 0.05, 0.1), policy="bias"))
    assert pickle.loads(pickle.dumps(spec)) == spec  # sent to Dask workers
    with pytest.raises(ConfigError, match="supervisors"):  # the no-monitor ablation is exact-only
        SumoCampaignSpec(episodes=1, supervisors=("hmhs-no-monitor",), measurement=spec.measurement)
    chunk = run_chunk(spec, 0)
    seeds = chunk["episode"]["error_seed"]
    assert seeds.shape == (8,) and len(set(seeds.tolist())) == 8
    m = campaign_metrics(spec, [chunk])
    assert m["measurement"]["position_error"] == 0.25 and m["measurement"]["error_policy"] == "bias"
    for name in ("hmhs", "unaware"):
        s = m["supervisors"][name]
        assert s["collisions"] == 0 and s["episodes_ego_inconsistent"] == 0
    # the negative control decides differently on the same episodes and errors
    a, b = chunk["results"]["hmhs"], chunk["results"]["hmhs-ignore-errors"]
    assert not np.array_equal(a["override_steps"], b["override_steps"])


@pytest.mark.parametrize(("args", "message"), [
    (["--speed-error", "-1"], "error: --speed-error: must be finite and >= 0 (got -1.0)"),
    (["--actuation-delay", "0.05"], "error: --actuation-delay: must be a multiple of dt = 0.1"),
    (["--error-policy", "gauss"], "error: --error-policy: must be one of"),
])
@pytest.mark.parametrize("command", [["sumo", "run"], ["sumo", "evaluate"]])
def test_bad_measurement_option_fails_in_one_line(tmp_path, capsys, monkeypatch, command, args, message):
    from tests.test_app import cli  # the suite's one CLI runner

    code, out, err = cli(capsys, monkeypatch, *command, "--out", str(tmp_path / "x"), *args)
    assert code == 2
    assert err.strip().startswith(message) and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
