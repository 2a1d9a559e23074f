"""Example 3 (Sec. VII, Fig. 2): analytic strips/wedges, grid soundness, the witness, the figure."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from hmhs.errors import ConfigError
from hmhs.examples import example3 as e3
from hmhs.sets import Grid

GRID = Grid([-4.0, -4.0], [3.0, 3.0], (71, 71))


def _brute_cone_hits(x, g1, g2, n_dir=60, n_s=120):
    """Points of the cone hit Bad: sample directions and distances (one-sided check)."""
    lam = np.linspace(0, 1, n_dir)[:, None]
    dirs = (1 - lam) * g1 + lam * g2
    s = np.linspace(0, 12, n_s)[None, :, None]
    pts = x[None, None, :] + s * dirs[:, None, :]
    return bool(np.any(e3.BAD.contains(pts)))


def test_cone_reach_set_matches_brute_force():
    rng = np.random.default_rng(3)
    xs = rng.uniform(-4, 3, (60, 2))
    for g1, g2 in ((e3.A["q1"], e3.A["q2"]), (e3.A["q1"], e3.A["q1"] + e3.DIAG), (e3.A["q1"], e3.A["q1"])):
        s = e3.ConeReachSet(e3.BAD, g1, g2)
        got = s.contains(xs)
        for x, g in zip(xs, got, strict=True):
            if _brute_cone_hits(x, g1, g2):
                assert g  # brute force found a hit: the exact test must agree
        # and the exact test is not trivially true: far right/up points are outside
        assert not s.contains(np.array([2.5, 2.5]))


def test_eq5_witness_in_hat_c_not_in_c():
    w = e3.find_witness("eq5", 0.05, "control", GRID)
    assert w is not None
    assert e3.analytic_pre(e3.QO, "eq5").contains(w)
    assert not e3.analytic_pre(e3.Q1, "eq5").contains(w) and not e3.analytic_pre(e3.Q2, "eq5").contains(w)


def test_eq6_readings():
    # Def. 17 reading (controller picks u): the per-mode wedges leave a gap: still C != Ĉ
    w = e3.find_witness("eq6", 0.05, "control", GRID)
    assert w is not None and w[0] < -1 and abs(w[0] - w[1]) < 1e-9
    # the paper's reading (u uncontrolled): equality on the window for small u_min ...
    assert e3.find_witness("eq6", 0.05, "uncontrolled", GRID) is None
    # ... but not for a large u_min (the gap around the diagonal grows with u_min)
    assert e3.find_witness("eq6", 0.6, "uncontrolled", GRID) is not None


def test_dependence_on_u_min():
    nodes = GRID.nodes()
    for variant in ("eq5", "eq6"):
        ref = e3.analytic_pre(e3.Q1, variant, 0.05).contains(nodes)
        for u_min in (0.2, 0.9):
            assert np.array_equal(ref, e3.analytic_pre(e3.Q1, variant, u_min).contains(nodes))
    # u_min = 0: the controller may stop; eq. (5) collapses to Bad
    stop = e3.analytic_pre(e3.Q1, "eq5", 0.0).contains(nodes)
    assert np.array_equal(stop, e3.BAD.contains(nodes))
    with pytest.raises(ConfigError, match="variant"):
        e3.system("eq7")
    with pytest.raises(ConfigError, match="u_min"):
        e3.system("eq5", u_min=-0.1)


@pytest.mark.parametrize("variant", ["eq5", "eq6"])
def test_grid_sets_contain_analytic_and_converge(variant):
    ious = []
    for shape, k in (((15, 15), 6), ((29, 29), 12)):
        s = e3.grid_settings(shape=shape, substeps=3 * shape[0], mixture=k)
        sets = e3.grid_pre_sets(variant, 0.05, "control", s)
        nodes = s.grid.nodes()
        for key, g in sets.items():
            exact = e3.analytic_pre(key, variant, 0.05).contains(nodes)
            assert not np.any(exact & ~g.mask), f"grid Pre{sorted(key)} misses analytic nodes"
        exact = e3.analytic_pre(e3.Q1, variant).contains(nodes)
        m = sets[e3.Q1].mask
        ious.append(np.count_nonzero(exact & m) / np.count_nonzero(exact | m))
    assert ious[1] >= ious[0] and ious[1] > 0.9
    # the witness certified with grid sets (over-approximations of Pre(q_i, Bad)): not in C
    w = e3.find_witness(variant, 0.05, "control", s.grid, (sets[e3.Q1], sets[e3.Q2]))
    assert w is not None and sets[e3.QO].contains(w)


def test_figure_and_cli(tmp_path, capsys):
    s = e3.grid_settings(shape=(15, 15), substeps=45, mixture=6)
    from hmhs.app.figure import figure
    from hmhs.pre.grid import conservatism, target_cells

    paths = figure("example3", tmp_path / "a", settings=s, progress=False)
    assert [p.name for p in paths] == ["fig2.png", "fig2_paper_reading.png"]
    # how conservative each grid set may be: one line per set, the counts of conservatism()
    out = capsys.readouterr().out
    cells, nodes = e3.grid_pre_pairs("eq5", 0.05, "control", s)[e3.QO]
    c = conservatism(cells, nodes, target_cells(e3.BAD, s.grid))
    assert 0 < c["freed"] < c["captured"] and 0 < c["band"] <= c["captured"]
    assert f"eq5 Pre(qo, Bad): {c['captured']} cells besides Bad, {c['freed']} " in out
    assert out.count("freed at the node") == 6
    assert all(p.stat().st_size > 10_000 for p in paths)
    from hmhs.cli import app

    r = CliRunner().invoke(app, ["figure", "nope", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2
