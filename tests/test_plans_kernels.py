"""Differential test: the fast plan kernels against the reference kernels, bit for bit.

``PlanSupervisor(kernels="fast")`` (the default) runs the per-zone bisections of a switch-once
sub-family lazily and stops the search once the gaps they guarantee cover every plan;
``kernels="reference"`` finishes every bisection. The Prop. 15 membership kernel evaluates its
time bounds with selects instead of branches. Both must give identical
decisions, inputs and capture-set memberships (``np.array_equal``, never a tolerance) on 1e5
seeded states per N = 2, 3, 4 and per plan family: states with real conflicts and uniform states
over the scene, random per-agent estimates and desired inputs.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.scenes import conflict_states, random_scene
from hmhs.supervisor.plans import PlanSupervisor

N_STATES = 100_000


def _pair(scene):
    fast = scene.supervisor()
    ref = PlanSupervisor(fast.ego, fast.u_bounds, fast.agents, fast.zones, scene.accel_bounds,
                         fast.dt, family=fast.family, horizon=fast.horizon,
                         kernels="reference")
    assert fast.kernels == "fast"
    return fast, ref


def _states(scene, rng, n):
    x = conflict_states(scene, rng, n)
    half = n // 2
    x[half:, 0] = rng.uniform(0.0, max(z.ego[1] for _, z in scene.zones) + 20.0, n - half)
    x[half:, 1] = rng.uniform(scene.ego.vmin, scene.ego.vmax, n - half)
    for i, a in enumerate(scene.agents):
        x[half:, 2 + 2 * i] = rng.uniform(0.0, max(z.agent[1] for z in a.zones) + 20.0, n - half)
        x[half:, 3 + 2 * i] = rng.uniform(a.dynamics.vmin, a.dynamics.vmax, n - half)
    return x


# (N, family, scene options): stopping vehicles (vmin = 0) and an agent with two zones included
CASES = [
    (2, "constant", {"vmin": 0.0}),
    (2, "switch-once", {"vmin": 0.0}),
    (3, "constant", {"two_zone_agent": True}),
    (3, "switch-once", {"two_zone_agent": True}),
    (4, "constant", {}),
    (4, "switch-once", {}),
]


@pytest.mark.parametrize(("n_agents", "family", "opts"), CASES)
def test_fast_kernels_equal_reference(n_agents, family, opts):
    scene = random_scene(4 + n_agents, n_agents, family=family, **opts)
    fast, ref = _pair(scene)
    rng = np.random.default_rng(100 + n_agents)
    x = _states(scene, rng, N_STATES)
    idx = np.column_stack([rng.integers(0, len(q), N_STATES) for q in fast.estimates])
    ud = rng.uniform(*fast.u_bounds, N_STATES)
    uf, of = fast.decide_batch(idx, x, ud)
    ur, orf = ref.decide_batch(idx, x, ud)
    assert np.array_equal(of, orf)
    assert np.array_equal(uf, ur)
    assert 0.02 < of.mean() < 0.98  # both outcomes occur: the test can tell the paths apart
    for est in (scene.initial_estimate, tuple(q[-1] for q in fast.estimates)):
        mf = fast.capture_set(est).contains(x)
        mr = ref.capture_set(est).contains(x)
        assert np.array_equal(mf, mr)
    assert 0.0 < mr.mean() < 1.0
    # robust use: separate ego states for BEFORE / AFTER, caller windows, margins
    k = 5_000
    t_in, t_out = fast.windows_batch(idx[:k], x[:k])
    eb = np.column_stack([x[:k, 0] - 0.5, np.maximum(x[:k, 1] - 0.3, fast.ego.vmin)])
    ea = x[:k, :2]
    rf = fast.decide_windows_batch(t_in, t_out, eb, ea, ud[:k], margin=True)
    rr = ref.decide_windows_batch(t_in, t_out, eb, ea, ud[:k], margin=True)
    for a, b in zip(rf, rr, strict=True):
        assert np.array_equal(a, b)
    # scalar path
    est0 = scene.initial_estimate
    for i in range(200):
        df = fast.decide(est0, x[i], ud[i])
        dr = ref.decide(est0, x[i], ud[i])
        assert (df.u, df.overridden) == (dr.u, dr.overridden)
        wf = fast.decide_windows(t_in[i], t_out[i], eb[i], ea[i], ud[i])
        wr = ref.decide_windows(t_in[i], t_out[i], eb[i], ea[i], ud[i])
        assert (wf.u, wf.overridden) == (wr.u, wr.overridden)
        assert wf.margin == wr.margin or (np.isnan(wf.margin) and np.isnan(wr.margin))


def test_kernels_option_is_checked():
    scene = random_scene(1, 2)
    sup = scene.supervisor()
    with pytest.raises(Exception, match="kernels"):
        PlanSupervisor(sup.ego, sup.u_bounds, sup.agents, sup.zones, scene.accel_bounds, sup.dt,
                       kernels="turbo")


# --- Prop. 15 (N = 1): the select-based membership kernel against the reference --------------


def _edge_states(rng, game, n):
    """Random states over [0, 600] m, with a share exactly on the zone ends and speed bounds."""
    a1, a2 = game.agent1, game.agent2
    x = np.column_stack([rng.uniform(0, 600, n), rng.uniform(a1.vmin, a1.vmax, n),
                         rng.uniform(0, 600, n), rng.uniform(a2.vmin, a2.vmax, n)])
    k = n // 10
    x[:k, 0] = rng.choice([*game.conflict1, 0.0], k)
    x[k:2 * k, 2] = rng.choice([*game.conflict2, 0.0], k)
    x[2 * k:3 * k, 1] = rng.choice([a1.vmin, a1.vmax], k)
    x[3 * k:4 * k, 3] = rng.choice([a2.vmin, a2.vmax], k)
    return x


@pytest.mark.parametrize("k2", [1e-4, 0.0, 5e-3])
def test_prop15_membership_kernel_equals_reference(k2):
    import dataclasses

    from hmhs.examples import intersection as ix
    from hmhs.pre.order import _pre_kernel, _pre_kernel_fast, _tol

    game = ix.game()
    game = dataclasses.replace(game, agent1=dataclasses.replace(game.agent1, k2=k2))
    rng = np.random.default_rng(7)
    x = _edge_states(rng, game, 1_000_000)
    g, tol = game.kernel_params(), _tol(game)
    for (u_in, u_out), (lo, hi) in [((game.u_low, game.u_high), (-1.0, 1.0)),
                                    ((0.3, 0.3), (-0.4, 0.2)),
                                    ((game.u_high, game.u_high), (0.0, 0.0))]:
        a = np.empty(len(x), dtype=np.bool_)
        b = np.empty(len(x), dtype=np.bool_)
        assert _pre_kernel(g, tol, u_in, u_out, lo, hi, x, a) == (-1, 0)
        assert _pre_kernel_fast(g, tol, u_in, u_out, lo, hi, x, b) == (-1, 0)
        assert np.array_equal(a, b)
        assert 0.0 < a.mean() < 1.0


def test_time_bounds_sel_equals_time_bounds():
    from hmhs._jit import njit
    from hmhs.kinematics import time_bounds, time_bounds_sel

    @njit
    def both(c, k2, v, vmin, vmax, dp, out):
        for i in range(c.shape[0]):
            out[i, 0], out[i, 1] = time_bounds(c[i], k2[i], v[i], vmin[i], vmax[i], dp[i])
            out[i, 2], out[i, 3] = time_bounds_sel(c[i], k2[i], v[i], vmin[i], vmax[i], dp[i])

    rng = np.random.default_rng(3)
    n = 400_000
    vmin = rng.choice([0.0, 2.0], n)
    vmax = rng.choice([25.0, 30.0], n)
    v = rng.uniform(vmin, vmax)
    v[: n // 8] = vmin[: n // 8]
    v[n // 8: n // 4] = vmax[n // 8: n // 4]
    c = rng.uniform(-3.0, 3.0, n)
    c[n // 4: n // 4 + n // 16] = 0.0
    k2 = rng.choice([0.0, 1e-4, 1e-2], n)
    dp = rng.uniform(-20.0, 600.0, n)
    dp[-n // 16:] = 0.0
    out = np.empty((n, 4))
    both(c, k2, v, vmin, vmax, dp, out)
    assert np.array_equal(out[:, :2], out[:, 2:])
