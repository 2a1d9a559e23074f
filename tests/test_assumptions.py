"""Sec. VII checks (hmhs.assumptions): intersection (both hold), Example 3, Prop. 20, chain test."""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.assumptions import (
    OrderFamily,
    chain_of_integrators,
    check_equivalence,
    def23_boxes,
    linear_terms,
    prop19_box,
    prop19_order,
    prop20,
)
from hmhs.errors import ModelError
from hmhs.estimator import trivial_estimator
from hmhs.examples import example3 as e3
from hmhs.examples import intersection as ix
from hmhs.model import HiddenModeSystem
from hmhs.sets import Box, Grid

P = ix.IntersectionParams()


def _inside_points(n=40, seed=0):
    rng = np.random.default_rng(seed)
    v = lambda: rng.uniform(P.vmin + 1e-3, P.vmax - 1e-3, n)  # noqa: E731
    return np.column_stack([rng.uniform(300, 650, n), v(), rng.uniform(300, 650, n), v()])


def _family():
    def field(x2, th):
        v = x2[..., 1]
        stop = ((v <= P.vmin) & (th < 0)) | ((v >= P.vmax) & (th > 0))
        return np.stack([v, np.where(stop, 0.0, th)], axis=-1)

    return OrderFamily(field, {q: (b - P.d_bar, b + P.d_bar) for q, b in P.beta.items()})


def test_intersection_satisfies_both_assumptions():
    sys_, est = ix.system(P), ix.estimator(P)
    rep = check_equivalence(
        sys_, est, points=_inside_points(), agent2_axes=(2, 3), family=_family(), betas=P.beta, d_bar=P.d_bar
    )
    assert rep.assumption1_holds is True and rep.assumption2_holds is True
    assert rep.theorem5.holds is True
    assert "Thm. 5: holds" in str(rep)
    # both sufficient conditions of Prop. 19 hold separately, too
    pts = _inside_points(20, 1)
    ctl = np.array([[-1.0], [1.0]])
    assert prop19_box(sys_, ix.Q1, (2, 3), pts, ctl).holds
    assert prop19_order(sys_, ix.Q1, (2, 3), _family(), pts).holds
    # and Def. 23 directly (box velocity sets) agrees with the chain test inside the speed bounds
    assert all(v.holds for v in def23_boxes(sys_, pts, ctl).values())


def test_intersection_at_vmax_mode_a_is_not_distinguishable():
    # the paper: "Assumption 2 is satisfied for x4 in (vmin, vmax)": at vmax mode a's only
    # velocity (0) is also one of mode c's
    pts = _inside_points(6, 2)
    pts[3:, 3] = P.vmax  # half inside the speed bounds (I_a = {a} there), half at vmax
    res = def23_boxes(ix.system(P), pts, np.array([[0.0]]))
    assert res["a"].holds is False and res["a"].witness[3] == P.vmax
    assert res["b"].holds is True


def test_prop19_failures_are_reported():
    sys_ = ix.system(P)
    pts = _inside_points(10, 3)
    gap = OrderFamily(_family().field, {"a": (0.2, 1.0), "b": (-1.0, -0.5)})
    v = prop19_order(sys_, frozenset({"a", "b"}), (2, 3), gap, pts)
    assert v.holds is None and "not connected" in v.reason
    wrong = OrderFamily(_family().field, {q: (0.0, 0.1) for q in P.beta})
    assert prop19_order(sys_, ix.Q1, (2, 3), wrong, pts).holds is None


def test_example3_assumption1_fails_with_witness():
    sys_ = e3.system("eq5")
    g = Grid([-4.0, -4.0], [3.0, 3.0], (36, 36))
    rng = np.random.default_rng(0)
    rep = check_equivalence(
        sys_,
        trivial_estimator(sys_),
        points=rng.uniform(-4, 3, (20, 2)),
        exact_pre=lambda k: e3.analytic_pre(k, "eq5"),
        grid=g,
    )
    (a1,) = rep.assumption1.values()
    assert a1.holds is False and a1.witness is not None
    w = a1.witness
    assert e3.analytic_pre(e3.QO, "eq5").contains(w) and not e3.analytic_pre(e3.Q1, "eq5").contains(w)
    assert rep.assumption2_holds is True  # the two directions are told apart for u >= u_min > 0
    assert rep.theorem5.holds is None and "Assumption 1 fails" in rep.theorem5.reason


def _linear_system(m1, m2, c2=(0.0, 0.0)):
    a = np.array([[0.0, 1.0], [0.0, -0.5]])

    def make(m, c):
        return lambda x, u, d: (
            x @ a.T + u[..., :1] * np.array([0.0, 1.0]) + d[..., :1] * np.asarray(m) + np.asarray(c)
        )

    return HiddenModeSystem(
        ["i", "j"],
        [],
        {},
        {"i": make(m1, (0, 0)), "j": make(m2, c2)},
        2,
        Box([-1.0], [1.0]),
        Box([-1.0], [1.0]),
        Box([5.0, -np.inf], [6.0, np.inf]),
    )


def test_prop20_linear_example():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-3, 3, (10, 2))
    sys_ = _linear_system((1.0, 0.0), (0.0, 1.0))  # disturbances act along different axes
    terms = linear_terms(sys_, "i", pts)
    assert terms is not None and np.allclose(terms[2][:, 0], [1.0, 0.0])
    rep = check_equivalence(sys_, trivial_estimator(sys_), points=pts)
    assert rep.assumption2["i"].holds and "Prop. 20" in rep.assumption2["i"].name
    # same disturbance direction and identical nominal dynamics: Prop. 20 cannot establish it
    same = _linear_system((0.0, 1.0), (0.0, 1.0))
    res = prop20(*[{q: linear_terms(same, q, pts)[k] for q in "ij"} for k in range(4)])
    assert res["i"].holds is None and "dimension 1" in res["i"].reason
    # M_i = 0 makes the test vacuous: reported, not claimed
    res0 = prop20(
        {"i": np.eye(2), "j": np.eye(2)},
        {"i": np.ones((2, 1)), "j": np.ones((2, 1))},
        {"i": np.zeros((2, 1)), "j": np.zeros((2, 1))},
    )
    assert res0["i"].holds is None and "vacuous" in res0["i"].reason
    # a non-affine field is not linear
    assert linear_terms(ix.system(P), "a", _inside_points(5)) is None


def test_chain_of_integrators():
    ok = chain_of_integrators({"a": 0.6, "c": 0.0, "b": -0.6}, 0.4)
    assert all(v.holds for v in ok.values())
    close = chain_of_integrators({"a": 0.3, "c": 0.0}, 0.4)
    assert close["a"].holds is None and "'c'" in close["a"].reason
    with pytest.raises(ModelError, match="d_bar"):
        chain_of_integrators({"a": 1.0}, float("nan"))
