"""Robust (corner) decisions of the N-agent supervisor (hmhs.scene) under measurement boxes."""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.errors import StateError
from hmhs.scenes.random import conflict_states, random_scene
from hmhs.supervisor.robust import scene_box_windows, scene_decide_box

SEED = 20261218


def _estimates(scene, rng):
    return tuple(est.modes[rng.integers(len(est.modes))] for est in scene.estimators)


@pytest.mark.parametrize(("n_agents", "family"), [(1, None), (2, "constant"), (2, "switch-once")])
def test_point_box_is_the_plain_decision(n_agents, family):
    scene = random_scene(SEED, n_agents, family=family)
    sup = scene.supervisor()
    rng = np.random.default_rng(SEED)
    x = conflict_states(scene, rng, 150)
    overridden = 0
    for k in range(x.shape[0]):
        est = _estimates(scene, rng)
        ud = rng.uniform(*scene.u_bounds)
        ref = sup.decide_full(est, x[k], ud)
        got = scene_decide_box(sup, est, x[k], x[k], ud)
        assert (got.u, got.overridden, got.margin) == (ref.u, ref.overridden, ref.margin)
        # the one-kernel scalar path (no margin search) decides the same
        fast = scene_decide_box(sup, est, x[k], x[k], ud, margin=False)
        assert (fast.u, fast.overridden) == (ref.u, ref.overridden) and np.isnan(fast.margin)
        lo, hi = x[k] - 0.1, x[k] + 0.1
        lo[1::2], hi[1::2] = x[k, 1::2], x[k, 1::2]  # speeds exact (in range), positions +-0.1 m
        wide, wide_fast = (scene_decide_box(sup, est, lo, hi, ud, margin=m) for m in (True, False))
        assert (wide.u, wide.overridden) == (wide_fast.u, wide_fast.overridden)
        overridden += ref.overridden
    assert 0 < overridden < x.shape[0]


@pytest.mark.parametrize("family", ["constant", "switch-once"])
def test_robust_input_is_admissible_from_every_sampled_state(family):
    """Dense sampling of the box (its 2^(2N+2) corners and random interior points): an input the
    robust decision returns with a feasible plan (margin >= 0) passes unchanged at every sample."""
    scene = random_scene(SEED + 1, 2, family=family)
    sup = scene.supervisor()
    rng = np.random.default_rng(SEED + 1)
    x = conflict_states(scene, rng, 40)
    dim = scene.state_dim
    err = np.tile([0.5, 0.05], dim // 2)
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * dim, indexing="ij")).reshape(dim, -1).T
    checked = 0
    for k in range(x.shape[0]):
        est = _estimates(scene, rng)
        lo, hi = x[k] - err, x[k] + err
        for i, dyn in enumerate([scene.ego, *[a.dynamics for a in scene.agents]]):
            lo[2 * i + 1] = np.clip(lo[2 * i + 1], dyn.vmin, dyn.vmax)
            hi[2 * i + 1] = np.clip(hi[2 * i + 1], dyn.vmin, dyn.vmax)
        d = scene_decide_box(sup, est, lo, hi, rng.uniform(*scene.u_bounds))
        if d.margin < 0:
            continue
        checked += 1
        pts = np.vstack([lo + corners * (hi - lo), lo + rng.random((30, dim)) * (hi - lo)])
        for s in pts:
            t_in, t_out = sup.windows(est, s)
            # the point-box windows are the plain ones
            b_in, b_out = scene_box_windows(sup, est, s, s)
            assert np.array_equal(t_in, b_in) and np.array_equal(t_out, b_out)
            at = sup.decide_windows(t_in, t_out, (s[0], s[1]), (s[0], s[1]), d.u)
            assert not at.overridden and at.u == d.u, (k, s)
    assert checked >= 10


def test_box_must_be_ordered():
    scene = random_scene(SEED, 1)
    sup = scene.supervisor()
    x = conflict_states(scene, np.random.default_rng(SEED), 1)[0]
    with pytest.raises(StateError, match="^box: lo, hi must be 4 numbers, lo <= hi"):
        scene_box_windows(sup, scene.initial_estimate, x + 1.0, x)
