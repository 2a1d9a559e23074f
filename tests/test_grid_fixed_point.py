"""One consistent fixed point on the grid (issue 14): Prop. 5, Alg. 1 / abstraction / Lemma 1.

Random 1-D systems ``ẋ = b_q u + d`` (the generator of tests/test_capture.py, whose exact Pre is
hmhs.pre.interval) with random valid estimators: the grid capture sets of the three methods
are identical and contain the exact ones at every node; the grid Pre passes the Prop. 5 probe.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hmhs import NonTerminationError
from hmhs.capture import capture_sets, check_pre, termination_check
from hmhs.estimator import Estimator
from hmhs.model import HiddenModeSystem
from hmhs.pre.grid import GridEdgeWarning, GridPre, GridPreSettings
from hmhs.sets import Box, Grid
from tests.test_capture import random_instance
from tests.wall_model import AB, B, WallParams, wall_estimator, wall_grid, wall_system


def _grid_instance(seed: int):
    h0, est0, exact, bad = random_instance(np.random.default_rng(seed))
    h = HiddenModeSystem(
        h0.modes, h0.events, h0.transitions,
        {q: (lambda x, u, d, g=exact.modes[q].gain: g * u + d) for q in h0.modes}, 1,
        h0.control_set, h0.disturbance_set, bad,
    )
    est = Estimator(est0.modes, est0.events, est0.transitions, initial=est0.initial, system=h)
    g = Grid([-4.0], [16.0], (81,))
    return h, est, exact, bad, GridPre(h, GridPreSettings(grid=g, dt=1.0, control_samples=5, substeps=8))


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
@example(seed=407)  # a loop {m0} <-> {m0,m1}: the fixed point drifted to the grid edge before
def test_grid_methods_agree_and_contain_the_exact_sets(seed):
    print("seed", seed)
    h, est, exact, bad, op = _grid_instance(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GridEdgeWarning)  # edges decide unbounded gaps here
        res = {m: capture_sets(est, bad, op, method=m) for m in ("abstraction", "lemma1")}
        if termination_check(est).terminates:
            res["fixed_point"] = capture_sets(est, bad, op, method="fixed_point")
        ref = capture_sets(est, bad, exact, method="abstraction")
        x = op.settings.grid.nodes()
        for q in est.modes:
            e = ref[q].contains(x)
            for m, r in res.items():
                assert not np.any(e & ~r[q].mask), (seed, m, sorted(q), "misses exact capture")
                assert np.array_equal(r[q].mask, res["abstraction"][q].mask), (seed, m, sorted(q))
        big = frozenset(h.modes)
        for q in est.modes:
            pc = check_pre(op, q, big, bad, bad.union(Box([-1.5], [-1.0])))
            assert pc.ok, (seed, sorted(q), pc)


def _wall_settings(p: WallParams) -> GridPreSettings:
    return GridPreSettings(
        grid=wall_grid(p, (25, 9)), dt=1.0, substeps=8,
        state_bounds=Box([-np.inf, 0.0], [np.inf, p.vmax]), hold_horizon=16.0, hold_substeps=40,
    )


def test_wall_methods_agree_and_pre_is_consistent():
    p = WallParams()
    s = wall_system(p)
    op = GridPre(s, _wall_settings(p))
    est = wall_estimator(s)
    res = {m: capture_sets(est, s.unsafe, op, method=m) for m in ("abstraction", "lemma1", "fixed_point")}
    for q in (AB, B):
        assert np.array_equal(res["abstraction"][q].mask, res["lemma1"][q].mask)
        assert np.array_equal(res["abstraction"][q].mask, res["fixed_point"][q].mask)
    assert res["abstraction"].iterations <= 4
    assert check_pre(op, B, AB, s.unsafe, s.unsafe.union(Box([20.0, 9.0], [21.0, 10.0]))).ok


def test_non_termination_advice_applies_to_the_method():
    from hmhs.sets import interval_union

    a, b = frozenset("a"), frozenset("b")
    loop = Estimator([a, b], ["y"], {(a, "y"): b, (b, "y"): a})
    chain = Estimator([a | b, b], ["y"], {(a | b, "y"): b})

    def growing_pre(modes, target):  # not a Pre: never idempotent
        (lo, hi), *_ = target.intervals()
        return interval_union((lo, hi + 1.0))

    bad = interval_union((0.0, 1.0))
    with pytest.raises(NonTerminationError, match="abstraction"):
        capture_sets(loop, bad, growing_pre, method="fixed_point", max_iterations=5)
    with pytest.raises(NonTerminationError, match="check_pre") as exc:
        capture_sets(chain, bad, growing_pre, method="abstraction")
    assert "use method='abstraction'" not in str(exc.value)
    with pytest.raises(NonTerminationError, match="Thm. 3"):
        capture_sets(chain, bad, growing_pre, method="fixed_point", max_iterations=5)


def test_own_result_for_more_modes_absorbs_the_target():
    """Pre(q̂, Bad ∪ G) = G for an own G = Pre(q̂' ⊇ q̂, Bad) (targets.absorbing_part)."""
    p = WallParams()
    s = wall_system(p)
    op = GridPre(s, _wall_settings(p))
    big = op(AB, s.unsafe)
    res = op(B, s.unsafe | big)
    assert np.array_equal(res.mask, big.mask) and res.modes == B
    # a target part outside G's tube target: no shortcut, computed (and contains G's cells)
    extra = Box([5.0, 0.0], [6.0, 1.0])
    res2 = op(B, s.unsafe | big | extra)
    assert res2.stats["sweeps"] > 0 and np.all(big.mask <= res2.mask)
    # an own result for fewer modes is not absorbing: computed
    small = op(B, s.unsafe)
    assert op(AB, s.unsafe | small).stats["sweeps"] > 0
