"""Grid Pre (hmhs.pre.grid): soundness against analytic/exact capture sets, convergence, Alg. 1."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmhs.capture import capture_sets
from hmhs.errors import ConfigError, SetError
from hmhs.model import HiddenModeSystem
from hmhs.pre.grid import GridEdgeWarning, GridPre, GridPreSettings, grid_pre, kuhn_simplices, target_cells
from hmhs.sets import Box, Grid, GridSet, interval_union

VMAX = 4.0
INF = np.inf
BAD = Box([10.0, -INF], [INF, INF])  # a wall at p = 10
REST = Box([-INF, 0.0], [np.nextafter(10.0, -INF), 0.0])  # at rest before the wall: safe for ever


def _brake_field(x, u, d):
    v = x[..., 1]
    a = u[..., 0] + d[..., 0]
    a = np.where(((v <= 0) & (a < 0)) | ((v >= VMAX) & (a > 0)), 0.0, a)
    return np.stack(np.broadcast_arrays(v, a), axis=-1)


def braking_system() -> HiddenModeSystem:
    """ṗ = v, v̇ = u + d (saturated to [0, VMAX]), u ∈ [−1, 1], d ∈ [−0.2, 0.2], Bad = {p >= 10}.

    Exact capture set: p + v² / (2 · 0.8) >= 10 (brake with u = −1 against d = +0.2).
    """
    return HiddenModeSystem(
        ["m"], [], {}, {"m": _brake_field}, 2, Box([-1.0], [1.0]), Box([-0.2], [0.2]), BAD
    )


def braking_settings(shape, dt=6.0, substeps=None, **kw) -> GridPreSettings:
    return GridPreSettings(
        grid=Grid([0.0, 0.0], [12.0, VMAX], shape),
        dt=dt,
        enclosure="monotone",
        substeps=substeps or max(4, shape[0]),
        integration_steps=1,
        state_bounds=Box([-INF, 0.0], [INF, VMAX]),
        safe_states=(REST,),
        **kw,
    )


def exact_braking(grid: Grid) -> np.ndarray:
    nodes = grid.nodes()
    return nodes[..., 0] + nodes[..., 1] ** 2 / 1.6 >= 10.0


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


# --- settings and bad input ----------------------------------------------------------------


def test_settings_validation():
    g = Grid([0, 0], [1, 1], (5, 5))
    with pytest.raises(ConfigError, match="dt"):
        GridPreSettings(grid=g, dt=0.0)
    with pytest.raises(ConfigError, match="enclosure"):
        GridPreSettings(grid=g, dt=1.0, enclosure="magic")
    with pytest.raises(ConfigError, match="blocks"):
        GridPreSettings(grid=g, dt=1.0, blocks=((0,), (0,)))
    with pytest.raises(ConfigError, match="safe_states"):
        GridPreSettings(grid=g, dt=1.0, safe_states=(Box([0], [1]),))
    with pytest.raises(ConfigError, match="lipschitz"):
        GridPreSettings(grid=g, dt=1.0, lipschitz=-np.ones((2, 2)))
    s = GridPreSettings(grid=g, dt=1.0, control_samples=3)
    assert s.control_grid(Box([-1.0], [1.0])).tolist() == [[-1.0], [0.0], [1.0]]


def test_structural_probes_reject_wrong_declarations():
    sys_ = braking_system()

    # the braking system is cooperative, but p̈ = −p is not: monotone enclosure must refuse it
    def osc(x, u, d):
        return np.stack([x[..., 1], -x[..., 0] + u[..., 0] + d[..., 0]], axis=-1)

    bad_sys = HiddenModeSystem(["m"], [], {}, {"m": osc}, 2, Box([-1.0], [1.0]), Box([0.0], [0.0]), BAD)
    with pytest.raises(ConfigError, match="cooperative"):
        GridPre(bad_sys, braking_settings((11, 5)))
    with pytest.raises(ConfigError, match="blocks"):
        GridPre(sys_, braking_settings((11, 5), blocks=((0,), (1,))))  # p depends on v


def test_target_decomposition_and_rounding():
    g = Grid([0.0], [10.0], (11,))
    cells = target_cells(interval_union((2.0, 3.0), (7.4, 7.6)), g)
    # closed cells node ± 0.5 that meet [2, 3]: nodes 2, 3 and the neighbours touching at 1.5..3.5
    assert np.flatnonzero(cells).tolist() == [2, 3, 7, 8]
    with pytest.raises(SetError, match="grid"):
        target_cells(GridSet(Grid([0.0], [1.0], (3,)), np.zeros(3, bool)), g)


def test_kuhn_subdivision_tiles_the_simplex():
    for m, k in ((2, 5), (3, 4), (4, 3)):
        s = kuhn_simplices(m, k)
        assert s.shape == (k ** (m - 1), m, m)
        assert np.allclose(s.sum(axis=-1), 1.0) and np.all(s >= -1e-12)
        # volumes add up to the volume of the simplex (all pieces have the same volume)
        vols = [abs(np.linalg.det(p[1:, 1:] - p[0, 1:])) for p in s] if m > 1 else [1.0]
        assert np.allclose(vols, vols[0])


# --- soundness and convergence -----------------------------------------------------------


def test_braking_sound_and_converging():
    sys_ = braking_system()
    ious_cells, ious_nodes = [], []
    for shape in ((21, 9), (41, 15), (81, 29)):
        op = GridPre(sys_, braking_settings(shape))
        cells = op({"m"}, BAD)
        nodes = op.node_level({"m"}, BAD, cells=cells)
        exact = exact_braking(cells.grid)
        assert not np.any(exact & ~cells.mask), "cell result misses an exactly captured node"
        assert not np.any(exact & ~nodes.mask), "node result misses an exactly captured node"
        assert np.all(nodes.mask <= cells.mask)
        ious_cells.append(_iou(exact, cells.mask))
        ious_nodes.append(_iou(exact, nodes.mask))
    assert ious_cells[0] < ious_cells[1] < ious_cells[2]
    assert ious_nodes[-1] > 0.99


def test_short_steps_are_sound_but_coarser():
    # the re-gridding drift of short steps, shown with the hold certificate switched off
    # (hold_horizon=None); the default certificate removes it (below)
    sys_ = braking_system()
    long_ = GridPre(sys_, braking_settings((61, 21), hold_horizon=None))({"m"}, BAD)
    with pytest.warns(GridEdgeWarning, match="fills the grid"):
        short = GridPre(sys_, braking_settings((61, 21), dt=0.5, substeps=4, hold_horizon=None))({"m"}, BAD)
    exact = exact_braking(long_.grid)
    assert not np.any(exact & ~short.mask)
    assert short.count() > long_.count()  # re-gridding at every step only adds capture
    held = GridPre(sys_, braking_settings((61, 21), dt=0.5, substeps=4))({"m"}, BAD)
    assert not np.any(exact & ~held.mask)
    assert held.count() < short.count()


def test_without_rest_states_the_drift_captures_everything():
    # documented limitation: a cell abstraction without the hold certificate (hold_horizon=None)
    # cannot certify "stop and stay" by itself; the default (hold_horizon="auto") can
    sys_ = braking_system()
    s = GridPreSettings(
        grid=Grid([0.0, 0.0], [12.0, VMAX], (31, 11)),
        dt=1.0,
        enclosure="monotone",
        substeps=4,
        state_bounds=Box([-INF, 0.0], [INF, VMAX]),
        hold_horizon=None,
    )
    with pytest.warns(GridEdgeWarning, match="fills the grid"):
        assert GridPre(sys_, s)({"m"}, BAD).mask.all()
    default = GridPre(sys_, dataclasses.replace(s, hold_horizon="auto"))
    assert default.settings.hold_horizon > 0
    res = default({"m"}, BAD)
    exact = exact_braking(res.grid)
    assert not np.any(exact & ~res.mask) and not res.mask.all()


def test_lipschitz_enclosure_on_a_linear_system_is_sound():
    # ẋ = −x + u + d on the line: exact capture of Bad = [2, 3] with u ∈ [−0.5, 0.5], d ∈ [0, 0.6]:
    # equilibria of the worst case x* = u + 0.6 ∈ [0.1, 1.1] never reach 2 from below; from above
    # 3 the state decays to at most 1.1 and must cross [2, 3]: capture = [2, ∞) ∩ grid.
    def lin(x, u, d):
        return -x + u + d

    sys_ = HiddenModeSystem(
        ["m"], [], {}, {"m": lin}, 1, Box([-0.5], [0.5]), Box([0.0], [0.6]), Box([2.0], [3.0])
    )
    g = Grid([-1.0], [5.0], (121,))
    s = GridPreSettings(
        grid=g, dt=0.2, substeps=2, lipschitz=np.ones((1, 1)), safe_states=(Box([-INF], [1.2]),)
    )
    res = GridPre(sys_, s).node_level({"m"}, Box([2.0], [3.0]))
    nodes = g.axes[0]
    assert res.mask[nodes >= 2.0].all()
    assert not res.mask[nodes <= 1.2].any()


def test_pre_properties_prop5():
    from hmhs.examples import example3 as e3

    s = e3.grid_settings(shape=(29, 29), substeps=56, mixture=8)
    op = GridPre(e3.system("eq5"), s)
    p1, po = op(e3.Q1, e3.BAD), op(e3.QO, e3.BAD)
    assert np.all(target_cells(e3.BAD, s.grid) <= p1.mask)  # (i) S ⊆ Pre(S)
    assert np.all(p1.mask <= po.mask)  # (iv) monotone in the estimate
    bigger = Box([0.5, 0.5], [2.0, 2.0])
    assert np.all(p1.mask <= op(e3.Q1, bigger).mask)  # (iii) monotone in S


def test_intersection_coarse_grid_sound_against_exact():
    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams()
    sys_ = ix.system(p)
    g = Grid([300.0, 0.0, 300.0, 0.0], [650.0, 30.0, 650.0, 30.0], (15, 7, 15, 7))
    safe = (
        Box([np.nextafter(p.U1, INF), -INF, -INF, -INF], [INF] * 4),
        Box([-INF, -INF, np.nextafter(p.U2, INF), -INF], [INF] * 4),
    )
    s = GridPreSettings(
        grid=g,
        dt=40.0,
        control_samples=3,
        substeps=200,
        integration_steps=1,
        enclosure="monotone",
        blocks=((0, 1), (2, 3)),
        safe_states=safe,
        state_bounds=Box([-INF, p.vmin, -INF, p.vmin], [INF, p.vmax, INF, p.vmax]),
    )
    op = GridPre(sys_, s)
    exact = ix.capture_sets(p)
    nodes = g.nodes()
    phys = (nodes[..., 1] >= p.vmin) & (nodes[..., 3] >= p.vmin)
    for q in (ix.Q1, ix.Q3):
        res = op.node_level(q, sys_.unsafe)
        ex = np.zeros(g.shape, bool)
        ex[phys] = exact[q].contains(nodes[phys])
        assert ex.any()
        assert not np.any(ex & ~res.mask)
        assert _iou(ex, res.mask & phys) > 0.6


# --- Alg. 1 with the grid Pre on a looping estimator (Example 2) ------------------------------


def test_alg1_on_a_loop_terminates_via_the_abstraction():
    from hmhs.examples import example2

    sys_ = example2.system()
    est = example2.estimator()
    g = Grid([-2.0], [6.0], (161,))
    s = GridPreSettings(
        grid=g,
        dt=0.5,
        control_samples=5,
        substeps=4,
        lipschitz=np.zeros((1, 1)),
        safe_states=(Box([np.nextafter(4.0, INF)], [INF]),),
    )
    pre = GridPre(sys_, s)
    res = capture_sets(est, sys_.unsafe, pre, method="abstraction")
    assert res.iterations <= 3 and res.termination is not None
    fixed = capture_sets(est, sys_.unsafe, pre, method="fixed_point", max_iterations=20)
    x = g.axes[0]
    for q in est.modes:
        m = res[q].mask
        # exact (hmhs.pre.interval, Example 2): Ĉ_q̂1 = Ĉ_q̂2 = (−∞, 4] (Alg. 1 after 3 steps)
        assert m[x <= 4.0].all(), "grid capture set misses exact capture"
        assert not m[x > 4.2].any()
        assert fixed[q].mask.tolist() == m.tolist()
    # the grid Pre reproduces Pre(q̂2, Bad) = Bad up to cell rounding
    p2 = pre.node_level(example2.Q2, sys_.unsafe)
    inside = sys_.unsafe.contains(x[:, None])
    assert np.all(inside <= p2.mask) and p2.count() <= inside.sum() + 2


def test_grid_pre_function_and_bad_target():
    sys_ = braking_system()
    s = braking_settings((21, 9))
    a = grid_pre(sys_, {"m"}, BAD, s)
    b = grid_pre(sys_, {"m"}, BAD, s, node_level=True)
    assert np.all(b.mask <= a.mask)
    from hmhs.sets import IntersectionSet

    with pytest.raises(SetError, match="target"):
        grid_pre(sys_, {"m"}, IntersectionSet(BAD, BAD), s)


def test_lipschitz_box_fast_path_matches_per_substep_tubes():
    from hmhs.pre.grid import lipschitz_box_bits

    rng = np.random.default_rng(0)
    nb, nu, P, db, K = 200, 2, 5, 2, 37
    c_lo = rng.uniform(-3, 3, (nb, 1, 1, db))
    c_hi = c_lo + rng.uniform(0, 0.2, (nb, 1, 1, db))
    plo = rng.uniform(-1, 2, (nb, nu, P, db))
    phi = plo + rng.uniform(0, 1, (nb, nu, P, db))
    plo[0, 0, 0, 0] = 0.0
    phi[1, 0, 0, 1] = 0.0
    blo = np.array([[1.0, 1.0], [-INF, 0.5]])
    bhi = np.array([[2.0, 2.0], [INF, 0.7]])
    tau = 0.1
    fast = lipschitz_box_bits(c_lo, c_hi, plo, phi, blo, bhi, tau, K)
    t = np.arange(K + 1) * tau
    slow = np.zeros_like(fast)
    for j in range(K):
        lo = c_lo + np.minimum(t[j] * plo, t[j + 1] * plo)
        hi = c_hi + np.maximum(t[j] * phi, t[j + 1] * phi)
        slow[..., j] = np.all((lo[..., None, :] <= bhi) & (hi[..., None, :] >= blo), axis=-1)
    assert slow.any() and np.array_equal(fast, slow)
