"""Tests of hmhs.capture: Alg. 1, kernel sets, the abstraction and Lemma 1, cross-checked.

The reference Pre is the exact interval Pre of hmhs.pre.interval; the three methods must agree,
and the paper's properties (Prop. 5, Prop. 6, Prop. 10) must hold on random instances.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hmhs import NonTerminationError
from hmhs.capture import (
    abstraction,
    algorithm1,
    capture_sets,
    kernel_sets,
    termination_check,
)
from hmhs.estimator import Estimator
from hmhs.examples import example2
from hmhs.model import HiddenModeSystem
from hmhs.pre.interval import IntervalMode, IntervalPre
from hmhs.sets import Box, interval_union

# --- Example 2 --------------------------------------------------------------------------------


def test_example2_stops_after_three_steps_at_pre_q1_bad():
    result = example2.analyze("fixed_point")
    pre, bad = example2.pre(), example2.unsafe()
    pre_q1 = pre(example2.Q1, bad)
    pre_q2 = pre(example2.Q2, bad)
    assert not pre_q1.equals(pre_q2)  # the instance is not degenerate
    assert result.iterations == 3
    s1, s2, s3 = (step.sets for step in result.trace)
    assert s1[example2.Q1].equals(pre_q1) and s1[example2.Q2].equals(pre_q2)
    assert s2[example2.Q1].equals(pre_q1) and s2[example2.Q2].equals(pre_q1)
    assert not result.trace[2].changed
    assert result[example2.Q1].equals(pre_q1) and result[example2.Q2].equals(pre_q1)
    assert result.termination.terminates


def test_example2_methods_agree():
    ref = example2.analyze("fixed_point")
    for method in ("abstraction", "lemma1"):
        other = example2.analyze(method)
        for q in ref:
            assert other[q].equals(ref[q]), method


# --- random instances -------------------------------------------------------------------------

MODE_NAMES = ["m0", "m1", "m2", "m3"]


def random_instance(rng: np.random.Generator):
    """A random system on the line, a random valid estimator for it, and Bad."""
    n = int(rng.integers(2, 5))
    names = MODE_NAMES[:n]
    modes = {}
    for q in names:
        lo = float(rng.choice([-0.3, -0.2, -0.1, 0.0, 0.1, 0.2]))
        modes[q] = IntervalMode(
            float(rng.choice([0.2, 0.5, 1.0])), lo, lo + float(rng.choice([0.0, 0.1, 0.3]))
        )
    transitions = {}
    for q in names:
        for e in range(2):
            if rng.random() < 0.4:
                transitions[(q, f"s{e}")] = str(rng.choice(names))
    bad = interval_union(
        *[(float(a), float(a) + 1.0) for a in sorted(rng.choice(np.arange(0, 12, 2), size=3, replace=False))]
    )
    h = HiddenModeSystem(
        modes=names,
        events=["s0", "s1"],
        transitions=transitions,
        dynamics={q: (lambda x, u, d: u + d) for q in names},
        state_dim=1,
        control_set=Box([-0.5], [0.5]),
        disturbance_set={q: Box([m.d_low], [m.d_high]) for q, m in modes.items()},
        unsafe=bad,
    )
    # Estimator modes: random non-empty subsets closed under "Reach of" (so resets exist).
    subsets = [frozenset(c) for r in range(1, n + 1) for c in itertools.combinations(names, r)]
    chosen = {subsets[i] for i in rng.choice(len(subsets), size=min(4, len(subsets)), replace=False)}
    chosen |= {h.reach(q) for q in list(chosen)}
    chosen.add(frozenset(names))
    est_modes = sorted(chosen, key=lambda q: (-len(q), sorted(q)))
    est_transitions = {}
    for q in est_modes:
        closure = h.reach(q)
        if closure != q:
            est_transitions[(q, "reset")] = closure
        for y in ("y0", "y1"):
            inside = [t for t in est_modes if t <= closure]
            if rng.random() < 0.6:
                est_transitions[(q, y)] = inside[int(rng.integers(len(inside)))]
    est = Estimator(est_modes, ["reset", "y0", "y1"], est_transitions, initial=frozenset(names), system=h)
    return h, est, IntervalPre(modes, -0.5, 0.5), bad


@pytest.mark.parametrize("seed", range(40))
def test_three_methods_agree_and_paper_properties_hold(seed):
    h, est, pre, bad = random_instance(np.random.default_rng(seed))
    fixed = capture_sets(est, bad, pre, method="fixed_point")
    abst = capture_sets(est, bad, pre, method="abstraction")
    lemma = capture_sets(est, bad, pre, method="lemma1")
    for q in est.modes:
        assert fixed[q].equals(abst[q]), (seed, q)
        assert fixed[q].equals(lemma[q]), (seed, q)
        # Prop. 6: Ĉ_i = Pre(q̂_i, ∪ Ĉ_j ∪ Bad) over successors.
        target = bad
        for t in est.successors(q):
            target = target.union(fixed[t])
        assert pre(q, target).equals(fixed[q])
        # Nested along R̂: a successor's capture set is contained in its predecessor's.
        for t in est.successors(q):
            assert fixed[t].is_subset(fixed[q])
        assert bad.is_subset(fixed[q])
    # Prop. 10: one kernel, one capture set.
    for kernel in kernel_sets(est):
        first = next(iter(kernel))
        assert all(fixed[q].equals(fixed[first]) for q in kernel)


def test_abstraction_merges_kernels_def21():
    a, b, ab = frozenset("a"), frozenset("b"), frozenset("ab")
    est = Estimator([ab, a, b], ["y"], {(ab, "y"): a, (a, "y"): b, (b, "y"): a})
    abst = abstraction(est)
    assert set(abst.kernels) == {frozenset({ab}), frozenset({a, b})}
    assert ab in abst.modes  # union of the kernel {a},{b}
    loop = abst.kernel_of[a]
    assert abst.successors[loop] == {loop}
    verdict = termination_check(est)
    assert not verdict.terminates and verdict.offending == frozenset({a, b})


def test_plain_fixed_point_without_termination_raises_and_points_to_abstraction():
    a, b = frozenset("a"), frozenset("b")
    est = Estimator([a, b], ["y"], {(a, "y"): b, (b, "y"): a})

    def growing_pre(modes, target):  # not a Pre: never idempotent, so Alg. 1 cannot stop
        (lo, hi), *_ = target.intervals()
        return interval_union((lo, hi + 1.0))

    with pytest.raises(NonTerminationError, match="abstraction"):
        capture_sets(est, interval_union((0.0, 1.0)), growing_pre, method="fixed_point", max_iterations=15)


def test_algorithm1_trace_starts_from_empty():
    bad = interval_union((0.0, 1.0))
    pre = IntervalPre({"a": IntervalMode(1.0, -0.1, 0.1)}, -0.5, 0.5)
    sets, trace = algorithm1(["n"], {"n": ["n"]}, {"n": frozenset("a")}, bad, pre)
    assert len(trace) == 2 and trace[0].changed == {"n"} and not trace[1].changed
    assert sets["n"].equals(bad)


# --- Prop. 5 with the exact interval Pre (hypothesis) ----------------------------------------

mode_st = st.builds(
    lambda g, lo, w: IntervalMode(g, lo, lo + w),
    st.sampled_from([0.0, 0.2, 0.5, 1.0, -0.5]),
    st.sampled_from([-0.6, -0.3, -0.1, 0.0, 0.1, 0.3]),
    st.sampled_from([0.0, 0.1, 0.4]),
)
interval_st = st.tuples(st.integers(-6, 6), st.integers(0, 3)).map(
    lambda t: (float(t[0]), float(t[0] + t[1]))
)
union_st = st.lists(interval_st, min_size=1, max_size=4).map(lambda iv: interval_union(*iv))


@given(
    modes=st.lists(mode_st, min_size=3, max_size=3),
    s1=union_st,
    extra=union_st,
    small=st.sets(st.sampled_from(["p", "q", "r"]), min_size=1),
    more=st.sets(st.sampled_from(["p", "q", "r"])),
)
def test_prop5_properties(modes, s1, extra, small, more):
    pre = IntervalPre(dict(zip(["p", "q", "r"], modes, strict=True)), -0.5, 0.5)
    q1 = frozenset(small)
    q2 = q1 | frozenset(more)  # q1 ⊆ q2
    s2 = s1.union(extra)  # s1 ⊆ s2
    p = pre(q1, s1)
    assert s1.is_subset(p)  # (i)
    assert pre(q1, p).equals(p)  # (ii)
    assert p.is_subset(pre(q1, s2))  # (iii)
    assert p.is_subset(pre(q2, s1))  # (iv)
    assert pre(q2, pre(q1, s1)).equals(pre(q2, s1))  # (v)
    # (vi): Pre(q0, S0 ∪ Pre(q1, S1)) = Pre(q0, S0 ∪ S1) for q1 ⊆ q0.
    assert pre(q2, extra.union(pre(q1, s1))).equals(pre(q2, extra.union(s1)))


@given(modes=st.lists(mode_st, min_size=2, max_size=2), a=union_st, b=union_st, c=union_st, bad=union_st)
def test_operator_G_is_order_preserving(modes, a, b, c, bad):
    pre = IntervalPre(dict(zip(["p", "q"], modes, strict=True)), -0.5, 0.5)
    nodes = [frozenset("pq"), frozenset("p")]
    succ = {nodes[0]: nodes, nodes[1]: nodes}

    def G(S):
        return {n: pre(n, bad.union(S[nodes[0]]).union(S[nodes[1]])) for n in nodes}

    small = {nodes[0]: a, nodes[1]: b}
    large = {nodes[0]: a.union(c), nodes[1]: b.union(c)}
    g_small, g_large = G(small), G(large)
    assert all(g_small[n].is_subset(g_large[n]) for n in nodes)
    assert succ  # successors include both nodes, as Alg. 1 uses them
