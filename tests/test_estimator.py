"""Tests of hmhs.estimator: Def. 10 validation, the trivial estimator, the online protocol."""

from __future__ import annotations

import numpy as np
import pytest

from hmhs import EstimatorError
from hmhs.estimator import Estimator, OnlineEstimate, trivial_estimator
from tests.test_model import make

Q1, Q2, Q3 = frozenset("abc"), frozenset("cb"), frozenset("b")


def example1_system():
    """Example 1: Q = {a, b}, no transitions between a and b."""
    import numpy as np

    from hmhs.model import HiddenModeSystem
    from hmhs.sets import Box

    f = lambda beta: lambda x, u, d: np.stack([x[..., 1], beta + d[..., 0]], axis=-1)  # noqa: E731
    return HiddenModeSystem(
        modes=["a", "b"],
        events=[],
        transitions={},
        dynamics={"a": f(0.6), "b": f(-0.6)},
        state_dim=2,
        control_set=Box([0.0], [0.0]),
        disturbance_set=Box([-0.4], [0.4]),
        unsafe=Box([500.0, -np.inf], [550.0, np.inf]),
    )


def test_example1_estimator_validates():
    ab, a, b = frozenset("ab"), frozenset("a"), frozenset("b")
    est = Estimator([ab, a, b], ["y_a", "y_b"], {(ab, "y_a"): a, (ab, "y_b"): b}, system=example1_system())
    assert est.update(ab, "y_a") == a
    assert est.update(a, "y_b") == a  # unlisted: stays
    assert est.successors(ab) == {ab, a, b}


def test_section8_estimator_validates_and_table_matches_update():
    est = Estimator(
        [Q1, Q2, Q3], ["y_cb", "y_b"], {(Q1, "y_cb"): Q2, (Q1, "y_b"): Q3, (Q2, "y_b"): Q3}, system=make()
    )
    for q in est.modes:
        for e in ["eps", "y_cb", "y_b"]:
            assert est.modes[est.transition_table[est.index(q), est.event_index(e)]] == est.update(q, e)


@pytest.mark.parametrize(
    ("modes", "transitions", "needle"),
    [
        # (ii): from {b,c} the mode a is not reachable.
        ([Q1, Q2], {(Q2, "y"): Q1}, "transitions[{b,c}, 'y']: Def. 10 (ii)"),
        ([Q1, frozenset()], {}, "modes[1]: estimator mode must be non-empty"),
        ([Q1, frozenset({"a", "z"})], {}, "estimate {a,z}: holds modes not in the system"),
        # {a} is not Reach-closed and no event resets it to Reach({a}) = {a,b,c}.
        ([Q1, frozenset("a")], {(Q1, "y"): frozenset("a")}, "estimate {a}: Def. 10 needs an event resetting"),
        ([Q1], {(Q1, "y"): Q3}, "target is not an estimator mode"),
        ([Q1, Q3], {(Q1, "nope"): Q3}, "unknown event"),
    ],
)
def test_invalid_estimators_are_refused_naming_the_pair(modes, transitions, needle):
    with pytest.raises(EstimatorError) as info:
        Estimator(modes, ["y"], transitions, system=make())
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_initial_estimate_must_contain_initial_modes():
    with pytest.raises(EstimatorError, match="initial"):
        Estimator([Q1, Q2], ["y"], {(Q1, "y"): Q2}, initial=Q2, system=make())


def test_trivial_estimator():
    h = make(initial_modes=["a"])
    est = trivial_estimator(h)
    assert est.modes == (frozenset("a"), Q1)
    assert est.update(frozenset("a"), "reset") == Q1
    # Reach-closed initial set: a single mode.
    assert trivial_estimator(make()).modes == (Q1,)


class ThresholdRule:
    """Event y_b when the observation is negative, else eps."""

    def reset(self, batch):
        self.batch = batch

    def events(self, observation):
        return np.where(np.asarray(observation) < 0, 2, 0)


def test_online_estimate_batch_update():
    est = Estimator(
        [Q1, Q2, Q3], ["y_cb", "y_b"], {(Q1, "y_cb"): Q2, (Q1, "y_b"): Q3, (Q2, "y_b"): Q3}, system=make()
    )
    online = OnlineEstimate(est, ThresholdRule(), batch=3)
    online.update(np.array([1.0, -1.0, 1.0]))
    assert online.estimates == [Q1, Q3, Q1]
    online.update(np.array([-1.0, 1.0, 1.0]))
    assert online.estimates == [Q3, Q3, Q1]
