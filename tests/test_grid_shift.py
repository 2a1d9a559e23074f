"""The shift-invariance fast path of the grid Pre gives the same sets as integrating every node.

``GridPreSettings(shift_invariance=True)`` (default) integrates the enclosures once per class of
nodes that differ only along axes ``f`` does not depend on and moves the boxes (the flow
commutes with those shifts); ``False`` is the previous path. Both must give identical cell and
node sets, with and without the hold certificate, and the probe must not claim an axis ``f``
depends on.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from hmhs.capture import capture_sets
from hmhs.model import HiddenModeSystem
from hmhs.pre.grid import GridPre, GridPreSettings
from hmhs.sets import Box, Grid
from tests.wall_model import AB, INF, B, WallParams, wall_estimator, wall_grid, wall_system


def _wall_settings(p: WallParams) -> GridPreSettings:
    return GridPreSettings(
        grid=wall_grid(p, (25, 9)),
        dt=1.0,
        substeps=8,
        state_bounds=Box([-INF, 0.0], [INF, p.vmax]),
        hold_horizon=2.0 * p.vmax / p.decel(AB),
        hold_substeps=40,
    )


def _both(system, settings):
    return (
        GridPre(system, dataclasses.replace(settings, shift_invariance=True)),
        GridPre(system, dataclasses.replace(settings, shift_invariance=False)),
    )


def test_intersection_fast_path_identical_sets():
    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams()
    sys_ = ix.system(p)
    g = Grid([300.0, 0.0, 300.0, 0.0], [650.0, 30.0, 650.0, 30.0], (13, 6, 13, 6))
    s = GridPreSettings(
        grid=g,
        dt=40.0,
        substeps=120,
        integration_steps=1,
        enclosure="monotone",
        blocks=((0, 1), (2, 3)),
        safe_states=(
            Box([np.nextafter(p.U1, INF), -INF, -INF, -INF], [INF] * 4),
            Box([-INF, -INF, np.nextafter(p.U2, INF), -INF], [INF] * 4),
        ),
        state_bounds=Box([-INF, p.vmin, -INF, p.vmin], [INF, p.vmax, INF, p.vmax]),
    )
    fast, slow = _both(sys_, s)
    assert fast._shift_axes == {0, 2} and slow._shift_axes == frozenset()
    # speeds stay >= vmin > 0, so no state comes to rest: the default hold horizon resolves to None
    assert fast.settings.hold_horizon is None and slow.settings.hold_horizon is None
    assert "no state can come to rest" in fast.hold_choice["reason"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the edge warning (small grid) is not under test
        cf, cs = fast(ix.Q1, sys_.unsafe), slow(ix.Q1, sys_.unsafe)
    assert cf.mask.any() and not cf.mask.all()
    np.testing.assert_array_equal(cf.mask, cs.mask)
    nf = fast.node_level(ix.Q1, sys_.unsafe, cells=cf)
    ns = slow.node_level(ix.Q1, sys_.unsafe, cells=cs)
    np.testing.assert_array_equal(nf.mask, ns.mask)
    for a, b in zip(fast.tolerance_vector(ix.Q1), slow.tolerance_vector(ix.Q1), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_wall_hold_certificate_fast_path_identical_sets():
    p = WallParams()
    sys_ = wall_system(p)
    s = _wall_settings(p)
    fast, slow = _both(sys_, s)
    assert fast._shift_axes == {0}  # p: f does not depend on it, no state bound on it
    rf = capture_sets(wall_estimator(sys_), sys_.unsafe, fast)
    rs = capture_sets(wall_estimator(sys_), sys_.unsafe, slow)
    for q in (AB, B):
        assert rf[q].mask.any() and not rf[q].mask.all()
        np.testing.assert_array_equal(rf[q].mask, rs[q].mask)
        np.testing.assert_array_equal(
            fast.node_level(q, sys_.unsafe).mask, slow.node_level(q, sys_.unsafe).mask
        )


def test_probe_refuses_axes_f_depends_on_or_that_are_bounded():
    # a slope pushing harder further on (cooperative): f depends on p, so p is not shift invariant
    def field(x, u, d):
        v = x[..., 1]
        a = u[..., 0] + d[..., 0] + 1e-3 * np.maximum(x[..., 0] - 5.0, 0.0)
        return np.stack(np.broadcast_arrays(v, a), axis=-1)

    sys_ = HiddenModeSystem(
        ["m"], [], {}, {"m": field}, 2, Box([-1.0], [1.0]), Box([-0.2], [0.2]), Box([10.0, -INF], [INF, INF])
    )
    g = Grid([0.0, 0.0], [12.0, 4.0], (13, 5))
    op = GridPre(sys_, GridPreSettings(grid=g, dt=2.0, enclosure="monotone"))
    assert op._shift_axes == frozenset()
    # the wall model with a finite bound on p: clipping is not shift invariant
    p = WallParams()
    s = GridPreSettings(grid=wall_grid(p, (13, 5)), dt=1.0, state_bounds=Box([0.0, 0.0], [INF, p.vmax]))
    assert GridPre(wall_system(p), s)._shift_axes == frozenset()


class _EagerSupervisor:
    """The supervisor's previous decision rule: the hold certificate tested for every input first."""

    def __init__(self, sup):
        self.sup = sup

    def decide(self, estimate, x, ud):
        from hmhs.supervisor.grid import GridDecision, admissible, hold_admissible

        sup = self.sup
        ud = np.atleast_1d(np.asarray(ud, dtype=float))
        cand = np.vstack([ud[None], sup.pre.controls])
        ok = admissible(sup._short, estimate, sup._capture(estimate), x, controls=cand, hold=False)
        held = hold_admissible(sup._short, sup.pre.system.reach(frozenset(estimate)), x, cand) & ~ok
        if ok[0] or held[0]:
            sup._plan = (ud.copy(), np.inf) if held[0] else None
            return GridDecision(ud, False, True, np.inf if held[0] else 0.0)
        if sup._plan is not None:
            u, left = sup._plan
            left -= sup.dt
            sup._plan = (u, left) if left > 1e-12 * sup.pre.settings.dt else None
            return GridDecision(u.copy(), bool(np.any(u != ud)), True, max(left, 0.0))
        order = np.argsort(np.linalg.norm(sup.pre.controls - ud, axis=1), kind="stable")
        for i in order:
            if ok[1 + i] or held[1 + i]:
                sup._plan = (sup.pre.controls[i].copy(), np.inf) if held[1 + i] else None
                return GridDecision(sup.pre.controls[i].copy(), True, True, np.inf if held[1 + i] else 0.0)
        raise AssertionError("no certified input on this test path")


def test_lazy_hold_test_gives_the_same_decisions():
    from hmhs.supervisor.grid import GridSupervisor

    p = WallParams()
    sys_ = wall_system(p)
    # cheaper hold test (one RK4 step per substep, 20 substeps): the rule is under test here
    op = GridPre(sys_, dataclasses.replace(_wall_settings(p), integration_steps=1, hold_substeps=20))
    cap = dict(capture_sets(wall_estimator(sys_), sys_.unsafe, op))
    lazy, eager = GridSupervisor(op, cap, dt=0.2), GridSupervisor(op, cap, dt=0.2)
    ref = _EagerSupervisor(eager)
    f = sys_.dynamics["a"]
    x, seen = np.array([10.0, 6.0]), set()
    print("deterministic run, full throttle, d = +d_bar")
    for _ in range(30):  # a reckless driver runs into the refusals, plans and holds
        a, b = lazy.decide(AB, x, [p.u_high]), ref.decide(AB, x, [p.u_high])
        np.testing.assert_array_equal(a.u, b.u)
        assert (a.overridden, a.certified, a.plan_left) == (b.overridden, b.certified, b.plan_left)
        seen.add((a.overridden, a.plan_left > 0))
        for _ in range(10):
            x = x + 0.02 * f(x[None], np.atleast_1d(a.u)[None], np.array([[p.d_bar]]))[0]
            x[1] = min(max(x[1], 0.0), p.vmax)
    assert (False, False) in seen and (True, True) in seen  # passes and committed plans both met
