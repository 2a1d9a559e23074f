"""Grid Pre and grid supervisor against analytic references, scored node by node.

Two references, scored node by node with the current code:

- ``example3``: Example 3 / Fig. 2 (Sec. VII), eq. (5) and eq. (6), ``u_min = 0.05``, Def. 17
  reading, against the closed-form strips and wedges (``example3.analytic_pre``);
- ``intersection``: ``Ĉ_q̂ = Pre(Reach(q̂), Bad)`` (Lemma 1) of the intersection for the three
  estimates, against the order-preserving Pre of Prop. 15 (``intersection.capture_sets``).

Per set: analytically captured nodes the grid misses (must be 0), node-level and cell-level
IoU. Supervisor check: at random states (fixed seed, printed) where the analytic reference
says the driver's input is safe *by a margin* (Example 3: the box ``x ± r`` is outside the
analytic ``Ĉ``, after one sampling period at the driver's input; intersection: the exact
supervisor of Prop. 15 passes the input at every point of a 3^4 lattice of the box
``x ± r``), the grid supervisor must pass the input too. Printed per margin ``r`` (in cells):
the states tested and the share passed.

- ``wall``: the wall model (``tests/wall_model.py``: its three parameter sets at ``dt = 1``, the
  default one at ``dt = 0.5``, and the tutorial's 61×21 settings) with the *default* grid
  settings (no hold argument; ``--hold none`` switches the hold certificate off), Alg. 1 then
  the node refinement, against the analytic stopping-distance sets. The same checks run in
  ``tests/test_grid_wall.py`` and ``tests/test_tutorial.py``.

Usage::

    python benchmarks/bench_grid_references.py example3 --shapes 36 71
    python benchmarks/bench_grid_references.py intersection --shape 31 11 --states 300
    python benchmarks/bench_grid_references.py wall [--hold none]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return np.count_nonzero(a & b) / max(1, np.count_nonzero(a | b))


def _margin_table(rows: list[tuple[float, bool]], margins: list[float]) -> list[str]:
    """Pass rate of the grid supervisor among states safe by at least each margin (cells)."""
    out = []
    for r in margins:
        sel = [ok for m, ok in rows if m >= r]
        if sel:
            out.append(f"  margin >= {r:g} cells: {len(sel)} states, driver passed at {np.mean(sel):.1%}")
    return out


def run_example3(args) -> int:
    from hmhs.examples import example3 as e3
    from hmhs.pre.grid import GridPre
    from hmhs.sets import Box
    from hmhs.supervisor.grid import GridSupervisor

    rng = np.random.default_rng(args.seed)
    print(f"Example 3, u_min = 0.05, Def. 17 reading; seed {args.seed}")
    for variant in ("eq5", "eq6"):
        for n in args.shapes:
            mixture = max(4, round(48 * n / 141))
            s = e3.grid_settings(shape=(n, n), substeps=3 * n, mixture=mixture)
            t0, c0 = time.perf_counter(), time.process_time()
            sys_ = e3.system(variant, 0.05)
            cells = e3.grid_pre_sets(variant, 0.05, "control", s, node_level=False)
            nodes = e3.grid_pre_sets(variant, 0.05, "control", s, node_level=True)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            x = s.grid.nodes()
            parts = []
            for key, name in ((e3.Q1, "q1"), (e3.Q2, "q2"), (e3.QO, "q̂o")):
                ex = e3.analytic_pre(key, variant, 0.05).contains(x)
                miss = int(np.count_nonzero(ex & ~nodes[key].mask))
                miss_c = int(np.count_nonzero(ex & ~cells[key].mask))
                parts.append(
                    f"{name}: missed {miss} (cells {miss_c}), IoU nodes {_iou(ex, nodes[key].mask):.3f}, "
                    f"cells {_iou(ex, cells[key].mask):.3f}"
                )
            print(f"{variant} {n}x{n} (mixture {mixture}, substeps {3 * n}, {wall:.1f} s, {cpu:.1f} s CPU)")
            for line in parts:
                print("  " + line)
            # supervisor on the set-sound cells of q̂o, sampling 0.5 s, driver at full speed u = 1
            op = GridPre(sys_, s)
            sup = GridSupervisor(op, {e3.QO: cells[e3.QO]}, dt=0.5)
            h = float(s.grid.spacing[0])
            g1, g2 = e3.cone_directions(e3.QO, variant, 0.05)
            vmax = 3.0 if variant == "eq6" else 2.0  # largest velocity component at u = 1
            rows = []
            lo, hi = np.array([-4.0, -4.0]), np.array([3.0, 3.0])
            for xs in rng.uniform(lo, hi, size=(args.states, 2)):
                # analytic margin: largest r (cells) with the box xs ± (r h + one period's travel)
                # outside the analytic wedge (Bad − box meets the cone iff the point is in the
                # wedge of the inflated Bad)
                r = 0.0
                for k in np.arange(0.0, 8.01, 0.5):
                    pad = k * h + 0.5 * vmax
                    bad = Box(e3.BAD.lower - pad, e3.BAD.upper + pad)
                    if e3.ConeReachSet(bad, g1, g2).contains(xs[None])[0]:
                        break
                    r = k
                else:
                    r = 8.0
                if r < 1.0:
                    continue
                sup.reset()
                rows.append((r, not sup.decide(e3.QO, xs, [1.0]).overridden))
            for line in _margin_table(rows, [1, 2, 3, 4]):
                print(line)
    return 0


def run_intersection(args) -> int:
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    import bench_grid_vs_hj as b
    from hmhs.examples import intersection as ix
    from hmhs.pre.grid import GridPre
    from hmhs.supervisor.grid import GridSupervisor

    p = ix.IntersectionParams()
    sys_ = ix.system(p)
    grid = b._grid(*args.shape, args.vrange)
    t0, c0 = time.perf_counter(), time.process_time()
    op = GridPre(sys_, b.grid_settings(grid, 40.0, args.substeps, 3))
    exact = ix.capture_sets(p)
    nodes = grid.nodes()
    phys = (nodes[..., 1] >= p.vmin) & (nodes[..., 3] >= p.vmin)
    print(
        f"intersection, {'x'.join(map(str, args.shape * 2))} grid, v in {args.vrange}, "
        f"substeps {args.substeps}; seed {args.seed}; scored nodes (v >= vmin): {int(phys.sum())}"
    )
    cells = {}
    for q in (ix.Q1, ix.Q2, ix.Q3):
        ex = np.zeros(grid.shape, bool)
        ex[phys] = exact[q].contains(nodes[phys])
        key = sys_.reach(q)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the grid-edge warning: the edge is scored below
            c = op(key, sys_.unsafe)
        nd = op.node_level(key, sys_.unsafe, cells=c)
        cells[q] = c
        miss, miss_c = np.count_nonzero(ex & ~nd.mask), np.count_nonzero(ex & ~c.mask)
        print(
            f"  {sorted(q)}: exact {int(ex.sum())}, missed {miss} (cells {miss_c}), "
            f"IoU nodes {_iou(ex, nd.mask & phys):.3f}, cells {_iou(ex, c.mask & phys):.3f}"
        )
    print(f"  sets: {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU")
    # supervisor check, estimate {a,b,c}, sampling p.dt, driver input u_d random in U
    exact_sup = ix.supervisor(p)
    q1 = list(exact_sup.estimates).index(ix.Q1)
    sup = GridSupervisor(op, {ix.Q1: cells[ix.Q1]}, dt=p.dt)
    rng = np.random.default_rng(args.seed)
    h = grid.spacing
    lattice = np.stack(np.meshgrid(*[[-1.0, 0.0, 1.0]] * 4, indexing="ij"), axis=-1).reshape(-1, 4)
    rows = []
    lo = np.array([p.L1 - 150.0, p.vmin, p.L2 - 150.0, p.vmin])
    hi = np.array([p.U1, p.vmax, p.U2, p.vmax])
    tested = 0
    while tested < args.states:
        xs = rng.uniform(lo, hi)
        ud = float(rng.uniform(p.u_low, p.u_high))
        r = 0.0
        for k in (1.0, 2.0, 3.0, 4.0):
            pts = np.clip(xs + k * h * lattice, [-np.inf, p.vmin] * 2, [np.inf, p.vmax] * 2)
            _, over = exact_sup.decide_batch(np.full(len(pts), q1), pts, np.full(len(pts), ud))
            if over.any():
                break
            r = k
        if r < 1.0:
            continue
        tested += 1
        sup.reset()
        rows.append((r, not sup.decide(ix.Q1, xs, [ud]).overridden))
    for line in _margin_table(rows, [1, 2, 3, 4]):
        print(line)
    return 0


def run_wall(args) -> int:
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for tests
    from tests.test_grid_wall import PARAMS
    from tests.wall_model import AB, INF, B, WallParams, exact_wall, wall_estimator, wall_grid, wall_system

    from hmhs.capture import capture_sets
    from hmhs.pre.grid import GridPre, GridPreSettings
    from hmhs.sets import Box, Grid

    params = PARAMS
    cases = [(f"wall params {k}, 41x15, dt 1", p, wall_grid(p, (41, 15)), 1.0) for k, p in enumerate(params)]
    cases.append(("wall params 0, 41x15, dt 0.5", params[0], wall_grid(params[0], (41, 15)), 0.5))
    cases.append(("tutorial, 61x21, dt 1", WallParams(), Grid([0.0, 0.0], [36.0, 10.0], (61, 21)), 1.0))
    hold = {} if args.hold == "auto" else {"hold_horizon": None}
    print(f"wall model, default grid settings{'' if not hold else ', hold_horizon=None'}")
    for name, p, grid, dt in cases:
        s = wall_system(p)
        t0 = time.perf_counter()
        bounds = Box([-INF, 0.0], [INF, p.vmax])
        st = GridPreSettings(grid=grid, dt=dt, substeps=8, state_bounds=bounds, **hold)
        op = GridPre(s, st)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "fills the grid" without the certificate: scored below
            res = capture_sets(wall_estimator(s), s.unsafe, op)
        targets = {B: s.unsafe, AB: s.unsafe | res[B]}
        lines = []
        for q in (AB, B):
            ex, c = exact_wall(p, grid, q), res[q].mask
            nd = op.node_level(q, targets[q], cells=res[q]).mask
            lines.append(
                f"  {''.join(sorted(q))}: missed {int((ex & ~nd).sum())} (cells {int((ex & ~c).sum())}), "
                f"IoU nodes {_iou(ex, nd):.3f}, cells {_iou(ex, c):.3f}"
            )
        T = op.settings.hold_horizon
        print(
            f"{name}: hold_horizon {'None' if T is None else f'{T:.2f} s'}, "
            f"hold_substeps {op.settings.hold_substeps}, {time.perf_counter() - t0:.1f} s"
        )
        print("\n".join(lines))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reference", choices=["example3", "intersection", "wall"])
    ap.add_argument("--hold", choices=["auto", "none"], default="auto", help="wall: hold_horizon")
    ap.add_argument("--shapes", nargs="+", type=int, default=[36, 71], help="Example 3 grid sizes")
    ap.add_argument("--shape", nargs=2, type=int, default=[31, 11], metavar=("NPOS", "NVEL"))
    ap.add_argument("--vrange", nargs=2, type=float, default=[0.0, 30.0])
    ap.add_argument("--substeps", type=int, default=400)
    ap.add_argument("--states", type=int, default=200, help="supervisor test states")
    ap.add_argument("--seed", type=int, default=14)
    args = ap.parse_args(argv)
    runs = {"example3": run_example3, "intersection": run_intersection, "wall": run_wall}
    return runs[args.reference](args)


if __name__ == "__main__":
    sys.exit(main())
