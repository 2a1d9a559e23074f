"""Tests of hmhs.model: Def. 1-5, and one typed one-line error per bad field."""

from __future__ import annotations

import numpy as np
import pytest

from hmhs import ModelError
from hmhs.model import EPSILON, HiddenModeSystem, reach
from hmhs.sets import Box


def _field(beta):
    return lambda x, u, d: np.stack([x[..., 1], beta + u[..., 0] * 0 + d[..., 0]], axis=-1)


def make(**over):
    kwargs = dict(
        modes=["a", "c", "b"],
        events=["sigma"],
        transitions={("a", "sigma"): "c", ("c", "sigma"): "b"},
        dynamics={"a": _field(0.6), "c": _field(0.0), "b": _field(-0.6)},
        state_dim=2,
        control_set=Box([-1.0], [1.0]),
        disturbance_set=Box([-0.4], [0.4]),
        unsafe=Box([500.0, -np.inf], [550.0, np.inf]),
    )
    kwargs.update(over)
    return HiddenModeSystem(**kwargs)


def test_reach_is_the_transition_closure_def5():
    h = make()
    assert h.reach({"a"}) == {"a", "c", "b"}
    assert h.reach({"c"}) == {"c", "b"}
    assert h.reach({"b"}) == {"b"}
    assert h.reach(["a", "b"]) == {"a", "b", "c"}
    # A loop: everything on it is reachable from everything on it.
    assert reach({("x", "e"): "y", ("y", "e"): "x"}, {"y"}) == {"x", "y"}


def test_successor_and_silent_event():
    h = make()
    assert h.successor("a", "sigma") == "c"
    assert h.successor("b", "sigma") == "b"  # unlisted pair keeps the mode
    assert h.successor("a", EPSILON) == "a"
    assert h.initial_modes == {"a", "b", "c"}


def test_vector_field_is_vectorised_over_batches():
    h = make()
    x = np.zeros((5, 3, 2))
    x[..., 1] = 7.0
    out = h.vector_field("a", x, np.zeros((5, 3, 1)), np.full((5, 3, 1), 0.1))
    assert out.shape == (5, 3, 2)
    np.testing.assert_allclose(out[..., 0], 7.0)
    np.testing.assert_allclose(out[..., 1], 0.7)


def test_graph_has_one_edge_per_transition():
    g = make().graph()
    assert set(g.edges()) == {("a", "c"), ("c", "b")}


def test_per_mode_disturbance_boxes():
    h = make(disturbance_set={"a": Box([-0.4], [0.4]), "c": ([-0.2], [0.2]), "b": Box([-0.1], [0.1])})
    assert h.disturbance_for("c").upper[0] == pytest.approx(0.2)


BAD_FIELDS = [
    ({"modes": []}, "modes"),
    ({"modes": ["a", "a", "b"]}, "modes"),
    ({"events": [EPSILON]}, "events"),
    ({"transitions": {("z", "sigma"): "c"}}, "transitions['z', 'sigma']"),
    ({"transitions": {("a", "typo"): "c"}}, "unknown event"),
    ({"transitions": {("a", "sigma"): "zz"}}, "unknown target mode"),
    ({"transitions": {("a", EPSILON): "b"}}, "silent event must keep the mode"),
    ({"dynamics": {"a": _field(0.6), "c": _field(0.0)}}, "dynamics['b']"),
    ({"dynamics": {"a": _field(0.6), "c": _field(0.0), "b": 3.0}}, "must be callable"),
    ({"state_dim": 0}, "state_dim"),
    ({"control_set": ([1.0], [-1.0])}, "control_set"),
    ({"control_set": Box([-np.inf], [1.0])}, "control_set: must be bounded"),
    ({"disturbance_set": ([np.nan], [0.4])}, "disturbance_set"),
    ({"disturbance_set": {"a": Box([-0.4], [0.4])}}, "disturbance_set['c']"),
    ({"unsafe": Box([0.0], [1.0])}, "unsafe: must have dimension"),
    ({"initial_modes": ["q"]}, "initial_modes"),
    ({"initial_modes": []}, "initial_modes"),
    ({"state_names": ["p"]}, "state_names"),
]


@pytest.mark.parametrize(("override", "needle"), BAD_FIELDS)
def test_bad_fields_give_one_line_typed_errors(override, needle):
    with pytest.raises(ModelError) as info:
        make(**override)
    message = str(info.value)
    assert needle in message
    assert "\n" not in message
    assert isinstance(info.value, ValueError)


def test_unknown_mode_in_queries():
    with pytest.raises(ModelError, match="unknown modes"):
        make().reach({"q"})
