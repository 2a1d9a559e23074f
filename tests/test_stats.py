"""Campaign statistics: Wilson intervals, paired bootstrap differences, tri-state ordering checks.

Coverage is checked by simulation against known truths (seeds fixed and printed in the ids).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from hmhs.campaign.stats import (
    CONTRADICTED,
    EQUIVALENT,
    HOLDS,
    NOT_SIGNIFICANT,
    RELATIVE_MARGIN,
    clopper_pearson_interval,
    ordering_check,
    paired_difference,
    restrictiveness,
    wilson_interval,
)
from hmhs.errors import ConfigError


def test_wilson_matches_its_closed_form_and_has_near_nominal_coverage():
    # closed form at k = 0: upper = z² / (n + z²)
    z = 1.959963984540054
    assert wilson_interval(0, 20)[1] == pytest.approx(z * z / (20 + z * z), rel=1e-12)
    lo, hi = wilson_interval(30, 100)
    assert lo < 0.3 < hi and hi - lo < np.subtract(*clopper_pearson_interval(30, 100)[::-1])
    n = 200
    ks = np.arange(n + 1)
    for p in (0.02, 0.1, 0.5):
        cover = np.array([lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in ks)])
        coverage = float(np.sum(binom.pmf(ks, n, p)[cover]))
        assert 0.92 <= coverage <= 0.99, (p, coverage)
    with pytest.raises(ConfigError, match="k: must be an integer"):
        wilson_interval(5, 3)


@pytest.mark.parametrize("seed", [11, 12])
def test_paired_bootstrap_covers_the_true_mean_difference(seed):
    """95 % intervals of a known mean difference (skewed data, shared episode effect) cover it in
    about 95 % of 200 repetitions."""
    rng = np.random.default_rng(seed)
    true = 0.1
    hits = 0
    reps = 200
    for r in range(reps):
        base = rng.exponential(1.0, 150)
        a = base + rng.exponential(0.5, 150)            # mean 0.5 above base
        b = base + rng.exponential(0.4, 150)            # mean 0.4 above base
        d = paired_difference(a, b, resamples=400, seed=r)
        hits += d.low <= true <= d.high
    assert 0.88 <= hits / reps <= 0.99, hits / reps


def test_pairing_separates_what_independent_intervals_cannot():
    rng = np.random.default_rng(3)
    base = rng.exponential(1.0, 300)
    a, b = base, base + 0.02 + rng.normal(0.0, 0.005, 300)
    d = paired_difference(a, b)
    assert d.high < 0 and d.status(strict=True) == HOLDS
    assert d.mean == pytest.approx(np.mean(a) - np.mean(b))
    # the unpaired spread of each mean is ~ 1/sqrt(300) ≈ 0.06, three times the difference
    assert np.std(a) / np.sqrt(a.size) > 2 * abs(d.mean)


def test_tri_state_verdicts():
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 1.0, 400)
    assert ordering_check(x, x + 1.0, strict=True)["status"] == HOLDS
    assert ordering_check(x + 1.0, x, strict=True)["status"] == CONTRADICTED
    noisy = ordering_check(x, x + 0.01 + rng.normal(0, 1.0, 400), strict=True)
    assert noisy["status"] == NOT_SIGNIFICANT and noisy["holds"] is False
    assert noisy["ci"][0] < 0 < noisy["ci"][1] and noisy["episodes"] == 400
    same = ordering_check(x, x.copy(), strict=False)
    assert same["status"] == HOLDS and same["identical"] and same["ci"] == [0.0, 0.0]
    assert ordering_check(x, x.copy(), strict=True)["status"] == EQUIVALENT  # exactly equal


def test_margin_of_practical_equivalence():
    """A difference smaller than the margin never contradicts a claim; one larger still does."""
    rng = np.random.default_rng(9)
    base = rng.exponential(0.03, 400)
    tiny = base + 3e-4 + rng.normal(0.0, 1e-4, 400)      # "worse" by 1 % of the mean
    assert ordering_check(tiny, base, strict=False)["status"] == CONTRADICTED
    c = ordering_check(tiny, base, strict=False, relative_margin=RELATIVE_MARGIN)
    assert c["status"] == HOLDS and c["margin"] == pytest.approx(0.05 * base.mean())
    assert ordering_check(tiny, base, strict=True, relative_margin=RELATIVE_MARGIN)["status"] == EQUIVALENT
    big = base + 0.01 + rng.normal(0.0, 1e-4, 400)      # worse by a third of the mean
    assert ordering_check(big, base, strict=False, relative_margin=RELATIVE_MARGIN)["status"] == CONTRADICTED
    assert ordering_check(big, base, strict=True, relative_margin=RELATIVE_MARGIN)["status"] == CONTRADICTED
    better = base - 0.01 + rng.normal(0.0, 1e-4, 400)
    assert ordering_check(better, base, strict=True, relative_margin=RELATIVE_MARGIN)["status"] == HOLDS
    with pytest.raises(ConfigError, match="relative_margin"):
        ordering_check(base, base, strict=True, relative_margin=-1.0)


def test_same_seed_same_interval_and_bad_input():
    rng = np.random.default_rng(5)
    a, b = rng.normal(0, 1, 100), rng.normal(0, 1, 100)
    assert paired_difference(a, b, seed=2) == paired_difference(a, b, seed=2)
    with pytest.raises(ConfigError, match="a: must be 1-D"):
        paired_difference(a, b[:50])
    with pytest.raises(ConfigError, match="finite"):
        paired_difference(np.r_[a[:-1], np.nan], b)
    with pytest.raises(ConfigError, match="resamples"):
        paired_difference(a, b, resamples=10)


def test_restrictiveness_compares_neighbours():
    rng = np.random.default_rng(6)
    base = rng.exponential(1.0, 500)
    vals = {"p": base, "q": base + 0.5, "r": base + 0.5 + rng.normal(0, 1e-3, 500)}
    steps = restrictiveness(vals, ["p", "q", "r"])
    assert [(s["lower"], s["higher"]) for s in steps] == [("p", "q"), ("q", "r")]
    assert steps[0]["status"] == HOLDS and steps[1]["status"] == NOT_SIGNIFICANT


def test_evaluate_200_episodes_does_not_call_noise_a_contradiction(tmp_path):
    """The second command a user tries: oracle <= estimator differs by 3e-4 m/s² on 200 episodes
    (1 % of the mean), inside the margin, so the paper's ordering is not reported contradicted."""
    import json

    from typer.testing import CliRunner

    from hmhs.cli import app

    res = CliRunner().invoke(app, ["evaluate", "intersection", "--episodes", "200", "--out",
                                   str(tmp_path / "e"), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "contradicted" not in res.output
    checks = json.loads((tmp_path / "e" / "metrics.json").read_text())["ordering_checks"]
    c = checks["oracle<=estimator (mean_abs_u_minus_ud)"]
    assert c["ci"][0] > 0 and c["status"] == HOLDS and c["margin"] > c["ci"][1]
    assert all(len(line) <= 100 for line in res.output.splitlines() if "margin" in line)
