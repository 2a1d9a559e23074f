"""Campaigns: Clopper–Pearson, episode sampling, the probe, a reduced campaign, Dask invariance, CLI.

The full-size campaign (1e5 episodes) is in ``benchmarks/bench_campaign.py``; here 2000 episodes.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import binom

from hmhs.campaign import (
    SUPERVISORS,
    CampaignSpec,
    EpisodeDistribution,
    chunk_seed,
    clopper_pearson_interval,
    clopper_pearson_upper,
    model_context,
    run_campaign,
    run_chunk,
    run_variant,
    sample_episodes,
)
from hmhs.campaign.core import assert_correct
from hmhs.errors import ConfigError, EstimatorError
from hmhs.examples import intersection as ix
from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

P = PAPER
SEED = 20261213


# --- Clopper–Pearson ------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 10, 2000, 100000])
def test_zero_events_upper_bound_is_closed_form(n):
    assert clopper_pearson_upper(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-10)


@pytest.mark.parametrize("p_true", [0.003, 0.05, 0.4])
def test_upper_bound_has_exact_coverage_at_least_95_percent(p_true):
    n = 300
    ks = np.arange(n + 1)
    covered = np.array([clopper_pearson_upper(int(k), n) >= p_true for k in ks])
    coverage = float(np.sum(binom.pmf(ks, n, p_true)[covered]))
    assert coverage >= 0.95
    # and it is not trivially conservative: the bound at k is the p where P[X <= k] = 5 %
    k = 5
    assert binom.cdf(k, n, clopper_pearson_upper(k, n)) == pytest.approx(0.05, rel=1e-8)


def test_interval_brackets_the_estimate_and_refuses_bad_counts():
    lo, hi = clopper_pearson_interval(7, 100)
    assert lo < 0.07 < hi and clopper_pearson_upper(100, 100) == 1.0
    for k, n in [(-1, 5), (6, 5), (0, 0), (1.5, 5)]:
        with pytest.raises(ConfigError):
            clopper_pearson_upper(k, n)
    with pytest.raises(ConfigError):
        clopper_pearson_upper(0, 5, confidence=1.0)


# --- episodes ---------------------------------------------------------------------------------


def test_sampled_episodes_are_safe_starts_with_valid_switches_and_profiles():
    ctx = model_context(P)
    dist = EpisodeDistribution()
    b = sample_episodes(dist, P, 3000, 200, np.random.default_rng(1), ctx.capture_initial)
    assert b.size == 3000
    assert not np.any(ctx.capture_initial.contains(b.initial_state))
    sw = b.switch_times
    assert np.all(sw[:, 1] >= sw[:, 0]) and np.all(sw >= 0)
    assert np.all(np.abs(b.w) <= 1.0)
    # started in c (t_ac = 0 < t_cb) and in b (both 0) with roughly the configured weights
    start_b = np.mean((sw[:, 0] == 0) & (sw[:, 1] == 0))
    start_c = np.mean((sw[:, 0] == 0) & (sw[:, 1] > 0))
    assert abs(start_b - 0.2) < 0.04 and abs(start_c - 0.2) < 0.04
    assert set(np.unique(b.profile)) == {0, 1, 2, 3, 4} and set(np.unique(b.driver)) == {0, 1, 2}
    # bang-bang rows are ±1, constant rows constant
    assert np.all(np.abs(b.w[b.profile == 1]) == 1.0)
    assert np.all(np.ptp(b.w[b.profile == 3], axis=1) == 0.0)
    # same generator state, same batch
    b2 = sample_episodes(dist, P, 3000, 200, np.random.default_rng(1), ctx.capture_initial)
    assert np.array_equal(b.initial_state, b2.initial_state) and np.array_equal(b.w, b2.w)


@pytest.mark.parametrize(
    "kwargs",
    [{"p1": (10, 5)}, {"p_no_switch": 1.5}, {"disturbance_weights": {"gauss": 1.0}},
     {"driver_weights": {"constant": 0.0}}, {"initial_mode_weights": (1, 2)}, {"hold_mean": 0}],
)
def test_bad_distribution_raises_config_error(kwargs):
    with pytest.raises(ConfigError):
        EpisodeDistribution(**kwargs)


def test_speed_range_outside_the_model_is_refused():
    dist = EpisodeDistribution(v1=(1.0, 10.0))
    with pytest.raises(ConfigError, match="v1"):
        sample_episodes(dist, P, 10, 10, np.random.default_rng(0), model_context(P).capture_initial)


# --- the probe and the variants ------------------------------------------------------------


def _batch(n=300, steps=300, seed=3):
    ctx = model_context(P)
    b = sample_episodes(EpisodeDistribution(), P, n, steps, np.random.default_rng(seed), ctx.capture_initial)
    return ctx, b


def test_no_supervisor_variant_matches_a_plain_simulation():
    from hmhs.simulate import Scenario, simulate

    ctx, b = _batch()
    d = b.w * P.d_bar
    res = run_variant("none", ctx, b.initial_state, b.switch_times, d, 0.3, 30.0)
    plain = simulate(
        ix.closed_loop(P, supervised=False),
        Scenario(initial_state=b.initial_state, switch_times=b.switch_times, duration=30.0,
                 desired_input=0.3, disturbance=lambda t, x, m: d[:, round(t / P.dt)]),
        record=False,
    )
    assert np.array_equal(res["collision"], plain.collision)
    assert np.array_equal(res["min_separation"], plain.min_separation)
    assert res["collision"].any() and np.all(res["abs_du"] == 0)


def test_oracle_estimate_follows_reach_of_the_true_mode():
    ctx, b = _batch()
    steps = 300
    res = run_variant("oracle", ctx, b.initial_state, b.switch_times, b.w * P.d_bar, 0.0, steps * P.dt)
    # independent count: |Reach(a)| = 3, |Reach(c)| = 2, |Reach(b)| = 1 per step of each mode
    k = np.arange(steps)
    k_sw = np.ceil(b.switch_times / P.dt - 1e-9)
    mode = (k[None, :] >= k_sw[:, :1]).astype(int) + (k[None, :] >= k_sw[:, 1:]).astype(int)
    assert np.array_equal(res["size_sum"], np.sum(3 - mode, axis=1))
    assert np.all(res["violations"] == 0)


def test_probe_detects_an_incorrect_estimator():
    import dataclasses

    from hmhs.campaign.core import CampaignScene, run_scene_variant, scene_context
    from hmhs.examples.paper_scene import paper_intersection

    class Hasty:  # rules out a and c at once: wrong whenever the driver is not braking
        batch = 0

        def reset(self, batch):
            self.beta = np.full(batch, np.nan)

        def events(self, observation):
            return np.full(np.asarray(observation).shape[0], 2, dtype=np.int64)

    @dataclasses.dataclass(frozen=True)
    class HastyDetection:
        def build(self, scene, agent):
            return Hasty()

    scene = paper_intersection(P)
    hasty = dataclasses.replace(scene, agents=(dataclasses.replace(scene.agents[0],
                                                                   detection=HastyDetection()),))
    sctx = scene_context(CampaignScene(hasty))
    ctx, b = _batch(n=50, steps=50)
    res = run_scene_variant("estimator", sctx, b.initial_state, b.switch_times[:, None, :],
                            (b.w * P.d_bar)[:, None, :], 0.0, 5.0)
    assert res["violations"].sum() > 0
    with pytest.raises(EstimatorError, match="Def. 10"):
        assert_correct("estimator", res, "test")


def test_probe_refuses_a_call_order_it_cannot_measure():
    from hmhs.campaign import SceneProbe

    ctx = model_context(P).scene
    probe = SceneProbe(ctx, ctx.scene.supervisor(), 2, np.zeros((2, 1, 5)))
    x = np.array([[300.0, 10.0, 560.0, 10.0]] * 2)  # vehicle 2 past the conflict: u_d passes
    e = np.zeros((2, 1), dtype=np.int64)
    with pytest.raises(RuntimeError, match="disturbance"):
        probe.decide_batch(e, x, np.zeros(2))
    probe.disturbance(0.0, x, np.array([[0], [2]]))
    u, ov = probe.decide_batch(e, x, np.full(2, 0.5))
    assert np.array_equal(u, [0.5, 0.5]) and not ov.any() and probe.violations.tolist() == [0, 0]
    assert probe.size_sum.tolist() == [3, 3]


# --- a reduced campaign -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def campaign():
    # 45 s: 95 % of the episodes have vehicle 1 past the conflict zone by then (1e5 campaign)
    return run_campaign(CampaignSpec(params=PAPER, episodes=2000, chunk_size=1000, seed=SEED, duration=45.0))


def test_reduced_campaign_safety_and_correctness(campaign):
    m = campaign.metrics["supervisors"]
    assert list(m) == list(SUPERVISORS)
    assert int(np.sum(campaign.episode["safe_start"])) == 2000
    for name in SUPERVISORS[1:]:
        assert m[name]["collisions"] == 0, name
        assert m[name]["estimator"]["violation_steps"] == 0
        assert m[name]["estimator"]["correct_step_share"] == 1.0
        ub = m[name]["collision_rate_upper95"]
        assert ub == pytest.approx(clopper_pearson_upper(0, 2000))
    # without a supervisor the same episodes do collide (the campaign is not trivially safe)
    assert m["none"]["collisions"] > 100
    assert m["none"]["min_separation"]["min"] <= 0


def test_reduced_campaign_restrictiveness_ordering(campaign):
    m = campaign.metrics["supervisors"]
    share = {s: m[s]["override_step_share"] for s in SUPERVISORS}
    assert share["none"] == 0.0
    assert share["oracle"] <= share["estimator"] < share["unaware"]
    assert share["set-membership"] <= share["estimator"]
    size = {s: m[s]["estimator"]["mean_estimate_size"] for s in SUPERVISORS[1:]}
    assert size["oracle"] <= size["set-membership"] <= size["estimator"] < size["unaware"] == 3.0
    delay = {s: m[s]["estimator"]["time_to_singleton_after_b"]["median"] for s in ("set-membership",
                                                                                  "estimator")}
    assert delay["set-membership"] < delay["estimator"]
    assert m["oracle"]["estimator"]["time_to_singleton_after_b"]["max"] == 0.0
    paired = {s: m[s]["clear_time_paired"] for s in SUPERVISORS}
    assert len({p["episodes"] for p in paired.values()}) == 1 and paired["none"]["episodes"] > 1000
    assert m["unaware"]["estimator"]["singleton_share"] == 0.0


def test_report_table_json_and_figures(campaign, tmp_path):
    from hmhs.app import campaign_report as report

    rows = report.campaign_rows(campaign.metrics)
    assert len(rows) == 1 + len(SUPERVISORS) and rows[1][0] == "none"
    assert rows[3][1] == "0/2000"  # estimator: collisions / safe starts
    md = report.markdown_table(rows)
    assert md.count("\n") == len(rows) and "| oracle |" in md
    path = report.write_json(tmp_path / "m.json", {"x": float("nan"), "y": [1.0, float("inf")]})
    assert json.loads(path.read_text()) == {"x": None, "y": [1.0, None]}
    figs = report.campaign_figures(campaign, tmp_path)
    assert [f.name for f in figs] == ["override_rate.png", "separation_hist.png", "time_to_singleton.png"]


def test_chunks_are_deterministic_and_seeds_distinct():
    seeds = [chunk_seed(SEED, i) for i in range(50)]
    assert len(set(seeds)) == 50 and seeds == [chunk_seed(SEED, i) for i in range(50)]
    spec = CampaignSpec(params=PAPER, episodes=40, chunk_size=20, seed=5, duration=5.0,
                        supervisors=("estimator",))
    a, b = run_chunk(spec, 1), run_chunk(spec, 1)
    assert a["seed"] == b["seed"] == chunk_seed(5, 1)
    for k, v in a["results"]["estimator"].items():
        assert np.array_equal(v, b["results"]["estimator"][k], equal_nan=True), k
    with pytest.raises(ConfigError):
        run_chunk(spec, 2)


def _same(ref, other, label):
    assert other.chunk_seeds == ref.chunk_seeds
    for name in ref.spec.supervisors:
        for k, v in ref.results[name].items():
            assert np.array_equal(v, other.results[name][k], equal_nan=True), (label, name, k)
    a, b = dict(ref.metrics), dict(other.metrics)
    a["campaign"], b["campaign"] = {}, {}
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_results_identical_with_0_1_and_2_dask_workers():
    """Thread workers here (cheap); process workers at scale in benchmarks/bench_campaign.py."""
    from distributed import LocalCluster

    spec = CampaignSpec(params=PAPER, episodes=70, chunk_size=20, seed=9, duration=10.0)
    ref = run_campaign(spec)
    assert len(ref.chunk_seeds) == 4
    for workers in (1, 2):
        _same(ref, run_campaign(spec, workers=workers, processes=False), f"{workers} workers")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0") as c:
        _same(ref, run_campaign(spec, scheduler=c.scheduler_address), "scheduler address")


def test_a_spec_names_its_model_or_says_it_is_missing():
    from hmhs.campaign.falsify import FalsificationSpec

    for cls, kw in ((CampaignSpec, {"episodes": 10}), (FalsificationSpec, {})):
        with pytest.raises(ConfigError, match=r"^params: must be the model to simulate"):
            cls(**kw)
        with pytest.raises(ConfigError, match=r"^params: must be the model to simulate.*\(got 'str'\)"):
            cls(params="intersection", **kw)


@pytest.mark.parametrize(
    "kwargs",
    [{"episodes": 0}, {"episodes": 10, "chunk_size": 0}, {"episodes": 10, "supervisors": "magic"},
     {"episodes": 10, "seed": -1}, {"episodes": 10, "duration": 0.0},
     {"episodes": 10, "disturbance_scale": 0.0}],
)
def test_bad_spec_raises_config_error(kwargs):
    with pytest.raises(ConfigError):
        CampaignSpec(params=PAPER, **kwargs)


def test_enlarged_disturbance_is_not_asserted_and_can_break_safety():
    spec = CampaignSpec(params=PAPER, episodes=400, chunk_size=400, seed=4, disturbance_scale=1.5,
                        supervisors=("estimator", "oracle"))
    m = run_campaign(spec).metrics["supervisors"]
    # the model is violated: the supervisors' guarantee no longer holds on random episodes
    assert m["estimator"]["collisions"] + m["oracle"]["collisions"] > 0


# --- CLI ----------------------------------------------------------------------------------------


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-c", "from hmhs.cli import main; main()", *args],
        capture_output=True, text=True, timeout=300,
    )


def test_cli_evaluate_writes_metrics_and_figures(tmp_path):
    out = _cli("evaluate", "intersection", "--episodes", "40", "--chunk-size", "20", "--duration", "10",
               "--supervisor", "all", "--out", str(tmp_path), "--no-progress", "--seed", "3")
    assert out.returncode == 0, out.stderr
    assert "set-membership" in out.stdout and "seed 3" in out.stdout
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["campaign"]["seed"] == 3 and len(data["campaign"]["chunk_seeds"]) == 2
    assert set(data["supervisors"]) == set(SUPERVISORS)
    for name in ("override_rate.png", "separation_hist.png", "time_to_singleton.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_cli_evaluate_bad_input_is_one_line_exit_2():
    for args in (["evaluate", "crossing", "--episodes", "5", "--supervisor", "ignore:car"],
                 ["evaluate", "intersection", "--episodes", "5", "--supervisor", "magic"]):
        out = _cli(*args)
        assert out.returncode == 2, args
        assert out.stderr.strip().count("\n") == 0 and out.stderr.startswith("error:")


def test_reduced_campaign_orderings_carry_paired_intervals(campaign):
    """Ordering checks are tri-state with a paired interval; the printed lines say which
    neighbours the sample separates (2000 episodes, seed SEED)."""
    from hmhs.app import campaign_report as report
    from hmhs.campaign.stats import HOLDS, NOT_SIGNIFICANT, paired_difference

    met = campaign.metrics
    steps = campaign.spec.steps
    du = {s: campaign.results[s]["abs_du"] / steps for s in SUPERVISORS}
    for name, check in met["ordering_checks"].items():
        assert check["status"] in (HOLDS, NOT_SIGNIFICANT, "contradicted"), name
        lo, hi = check["ci"]
        assert lo <= check["mean_difference"] <= hi and check["episodes"] == 2000
    c = met["ordering_checks"]["estimator<unaware (mean_abs_u_minus_ud)"]
    ref = paired_difference(du["estimator"], du["unaware"])
    assert c["ci"] == [ref.low, ref.high] and c["status"] == ref.status(strict=True)
    order = met["restrictiveness_order"]
    assert [s["lower"] for s in met["restrictiveness"]] == order[:-1]
    text = report.restrictiveness_lines(met)
    assert text[0].startswith("restrictiveness (mean |u-ud|, ascending): " + order[0])
    for name, check in met["ordering_checks"].items():
        assert any(line.startswith(f"  check {name}: {check['status']} (") for line in text), name
    lo, hi = met["supervisors"]["estimator"]["override_episode_share_ci95"]
    assert lo <= met["supervisors"]["estimator"]["override_episode_share"] <= hi
