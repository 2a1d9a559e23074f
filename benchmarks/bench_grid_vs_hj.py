"""Grid Pre vs hj_reachability vs the exact Pre on the same 4-D intersection grid (Sec. VIII).

One run computes the capture set Ĉ_{a,b,c} = Pre({a,b,c}, Bad) (Lemma 1) of the intersection
model (``hmhs.examples.intersection``, default parameters) three ways, each in its own fresh
process so that its peak memory (max RSS) is its own:

- ``exact``: the order-preserving Pre of Prop. 15 (``hmhs.pre.order``), evaluated at the nodes;
- ``grid``: the sound grid Pre (``hmhs.pre.grid``), monotone enclosure, two decoupled blocks,
  the cell-level (set-sound) and the node-level result;
- ``hj``: hj_reachability (level sets, backward reachable tube of ``Bad`` over a finite
  horizon, controller maximises / vehicle-2 acceleration minimises the value), optional
  ``pip install hj-reachability jax`` (the ``bench`` extra).

Printed: wall time (s), peak RSS (MiB), captured nodes, IoU against exact, and the share of the
exactly captured nodes each method misses (soundness: must be 0 for the grid method). Nodes with
a speed below vmin (unphysical, outside the exact method's domain) are left out of the scores.

Usage::

    python benchmarks/bench_grid_vs_hj.py                       # 61x21x61x21, all three
    python benchmarks/bench_grid_vs_hj.py --shape 31 11 --methods exact grid
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import tempfile
import time

import numpy as np

P_RANGE = (300.0, 650.0)
V_RANGE = [0.0, 30.0]  # --vrange replaces it (the child processes get it through args)


def _grid(npos: int, nvel: int, vrange=None):
    from hmhs.sets import Grid

    v = V_RANGE if vrange is None else vrange
    lo = [P_RANGE[0], v[0], P_RANGE[0], v[0]]
    hi = [P_RANGE[1], v[1], P_RANGE[1], v[1]]
    return Grid(lo, hi, (npos, nvel, npos, nvel))


def grid_settings(grid, dt: float, substeps: int, controls: int):
    """The grid-Pre settings used for the intersection (docs/grid.md, "intersection")."""
    from hmhs.examples import intersection as ix
    from hmhs.pre.grid import GridPreSettings
    from hmhs.sets import Box

    p = ix.IntersectionParams()
    inf = np.inf
    # past the conflict zone a vehicle never comes back (speeds >= vmin > 0): safe for ever
    safe = (
        Box([np.nextafter(p.U1, inf), -inf, -inf, -inf], [inf] * 4),
        Box([-inf, -inf, np.nextafter(p.U2, inf), -inf], [inf] * 4),
    )
    return GridPreSettings(
        grid=grid,
        dt=dt,
        control_samples=controls,
        substeps=substeps,
        integration_steps=1,
        enclosure="monotone",
        blocks=((0, 1), (2, 3)),
        safe_states=safe,
        state_bounds=Box([-inf, p.vmin, -inf, p.vmin], [inf, p.vmax, inf, p.vmax]),
    )


def run_exact(shape, out: str, args) -> dict:
    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams()
    grid = _grid(*shape, args.vrange)
    t0, c0 = time.perf_counter(), time.process_time()
    sets = ix.capture_sets(p)
    nodes = grid.nodes()
    phys = (nodes[..., 1] >= p.vmin) & (nodes[..., 3] >= p.vmin)
    mask = np.zeros(grid.shape, dtype=bool)
    mask[phys] = sets[ix.Q1].contains(nodes[phys])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    np.save(out, mask)
    return {"wall": wall, "cpu": cpu}


def run_grid(shape, out: str, args) -> dict:
    from hmhs.examples import intersection as ix
    from hmhs.pre.grid import GridPre

    sys_ = ix.system()
    grid = _grid(*shape, args.vrange)
    t0, c0 = time.perf_counter(), time.process_time()
    op = GridPre(sys_, grid_settings(grid, args.dt, args.substeps, args.controls))
    cells = op(ix.Q1, sys_.unsafe)
    t_cells, c_cells = time.perf_counter() - t0, time.process_time() - c0
    nodes = op.node_level(ix.Q1, sys_.unsafe, cells=cells)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    np.save(out, nodes.mask)
    np.save(out.replace(".npy", "_cells.npy"), cells.mask)
    sweeps = cells.stats.get("sweeps")
    return {"wall": wall, "cpu": cpu, "wall_cells": t_cells, "cpu_cells": c_cells, "sweeps": sweeps}


def _a2_range(p):
    """Vehicle 2's acceleration range under {a,b,c} (f̂ of Def. 10: one connected interval)."""
    betas = list(p.beta.values())
    return min(betas) - p.d_bar, max(betas) + p.d_bar


def _hj_spaces(p):
    """hj control and disturbance boxes (the game's data, shared by both hj set-ups)."""
    import hj_reachability as hj
    import jax.numpy as jnp

    a_lo, a_hi = _a2_range(p)
    return (
        hj.sets.Box(jnp.array([p.u_low]), jnp.array([p.u_high])),
        hj.sets.Box(jnp.array([a_lo]), jnp.array([a_hi])),
    )


def run_hj(shape, out: str, args) -> dict:
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", False)
    import hj_reachability as hj

    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams()
    a_lo, a_hi = _a2_range(p)

    class Intersection(hj.dynamics.Dynamics):
        """x = (p1, v1, p2, v2); eq. (1)-(2) with speed saturation; u maximises, a2 minimises."""

        def __init__(self):
            super().__init__("max", "min", *_hj_spaces(p))

        @staticmethod
        def _sat(v, a):
            stop = ((v <= p.vmin) & (a < 0)) | ((v >= p.vmax) & (a > 0))
            return jnp.where(stop, 0.0, a)

        def __call__(self, state, control, disturbance, time):
            p1, v1, p2, v2 = state
            a1 = self._sat(v1, p.k1 * control[0] - p.k2 * v1**2 - p.k3)
            a2 = self._sat(v2, disturbance[0])
            return jnp.array([v1, a1, v2, a2])

        def optimal_control_and_disturbance(self, state, time, grad_value):
            # v̇1 is nondecreasing in u and v̇2 in a2 (saturation is monotone): bang-bang by sign
            u = jnp.where(grad_value[1] >= 0, p.u_high, p.u_low)
            d = jnp.where(grad_value[3] >= 0, a_lo, a_hi)
            return jnp.array([u]), jnp.array([d])

        def partial_max_magnitudes(self, state, time, value, grad_value_box):
            p1, v1, p2, v2 = state
            a1 = max(abs(p.k1 * p.u_low - p.k3), abs(p.k1 * p.u_high)) + p.k2 * v1**2
            return jnp.array([jnp.abs(v1), a1, jnp.abs(v2), max(abs(a_lo), abs(a_hi))])

    return _hj_solve(Intersection(), shape, out, args)


def _hj_solve(dynamics, shape, out: str, args) -> dict:
    """Backward reachable tube of Bad over ``args.horizon`` on the benchmark grid (both set-ups)."""
    import hj_reachability as hj
    import jax.numpy as jnp

    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams()
    grid_h = _grid(*shape, args.vrange)
    t0, c0 = time.perf_counter(), time.process_time()
    hgrid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.array(grid_h.lower), jnp.array(grid_h.upper)), grid_h.shape
    )
    s = hgrid.states
    l_x = jnp.maximum(
        jnp.maximum(p.L1 - s[..., 0], s[..., 0] - p.U1), jnp.maximum(p.L2 - s[..., 2], s[..., 2] - p.U2)
    )
    settings = hj.SolverSettings.with_accuracy(
        args.hj_accuracy, hamiltonian_postprocessor=hj.solver.backwards_reachable_tube
    )
    values = hj.step(settings, dynamics, hgrid, 0.0, l_x, -args.horizon, progress_bar=False)
    mask = np.asarray(values) <= 0.0
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    np.save(out, mask)
    return {"wall": wall, "cpu": cpu}


def run_hj_affine(shape, out: str, args) -> dict:
    """An independent hj_reachability set-up: ``ControlAndDisturbanceAffineDynamics``.

    ``ẋ = f(x) + G_u u + G_d a2`` with ``f = (v1, −k2 v1² − k3, v2, 0)``, ``G_u = k1 e2``,
    ``G_d = e4``; the speed saturation of eq. (1)-(2) is written as *state-dependent input
    boxes*: at ``v1 <= vmin`` the controls are cut to those with ``v̇1 >= 0`` (``u >= (k2 v1² +
    k3) / k1``), at ``v1 >= vmax`` to ``v̇1 <= 0``, and likewise ``a2 >= 0`` at ``v2 <= vmin``,
    ``a2 <= 0`` at ``v2 >= vmax``: the same sets of reachable velocities as the saturated field,
    so the same game as :func:`run_hj`, coded without its ``where``-saturation or its own
    bang-bang rule (hj's affine extreme points over the state's box).
    """
    import jax

    jax.config.update("jax_enable_x64", False)
    import hj_reachability as hj
    import jax.numpy as jnp

    from hmhs.examples import intersection as ix

    p = ix.IntersectionParams()
    a_lo, a_hi = _a2_range(p)

    class AffineIntersection(hj.dynamics.ControlAndDisturbanceAffineDynamics):
        def __init__(self):
            super().__init__("max", "min", *_hj_spaces(p))

        def open_loop_dynamics(self, state, time):
            p1, v1, p2, v2 = state
            return jnp.array([v1, -p.k2 * v1**2 - p.k3, v2, 0.0])

        def control_jacobian(self, state, time):
            return jnp.array([[0.0], [p.k1], [0.0], [0.0]])

        def disturbance_jacobian(self, state, time):
            return jnp.array([[0.0], [0.0], [0.0], [1.0]])

        def _boxes(self, state):
            _, v1, _, v2 = state
            drag = (p.k2 * v1**2 + p.k3) / p.k1  # the input with v̇1 = 0
            u_lo = jnp.where(v1 <= p.vmin, jnp.clip(drag, p.u_low, p.u_high), p.u_low)
            u_hi = jnp.where(v1 >= p.vmax, jnp.clip(drag, p.u_low, p.u_high), p.u_high)
            d_lo = jnp.where(v2 <= p.vmin, jnp.clip(0.0, a_lo, a_hi), a_lo)
            d_hi = jnp.where(v2 >= p.vmax, jnp.clip(0.0, a_lo, a_hi), a_hi)
            return (
                hj.sets.Box(jnp.array([u_lo]), jnp.array([u_hi])),
                hj.sets.Box(jnp.array([d_lo]), jnp.array([d_hi])),
            )

        def optimal_control_and_disturbance(self, state, time, grad_value):
            ubox, dbox = self._boxes(state)
            cdir = grad_value @ self.control_jacobian(state, time)  # control maximises
            ddir = -(grad_value @ self.disturbance_jacobian(state, time))  # a2 minimises
            return ubox.extreme_point(cdir), dbox.extreme_point(ddir)

    return _hj_solve(AffineIntersection(), shape, out, args)


RUNNERS = {"exact": run_exact, "grid": run_grid, "hj": run_hj, "hj_affine": run_hj_affine}


def _child(name, shape, out, args, queue):
    info = RUNNERS[name](shape, out, args)
    info["rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    queue.put(info)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", nargs=2, type=int, default=[61, 21], metavar=("NPOS", "NVEL"))
    ap.add_argument("--methods", nargs="+", default=["exact", "grid", "hj"], choices=list(RUNNERS))
    ap.add_argument("--dt", type=float, default=40.0, help="grid Pre step (s)")
    ap.add_argument("--substeps", type=int, default=400, help="grid Pre tube boxes per step")
    ap.add_argument("--controls", type=int, default=3, help="grid Pre control samples")
    ap.add_argument("--horizon", type=float, default=30.0, help="hj_reachability horizon (s)")
    ap.add_argument("--hj-accuracy", default="medium", choices=["low", "medium", "high", "very_high"])
    ap.add_argument(
        "--vrange", nargs=2, type=float, default=list(V_RANGE), metavar=("VLO", "VHI"),
        help="speed axis of the grid (m/s); [2, 30] puts the lowest node at vmin",
    )
    args = ap.parse_args(argv)
    methods = ["exact"] + [m for m in args.methods if m != "exact"]
    ctx = mp.get_context("spawn")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in methods:
            out = os.path.join(tmp, f"{name}.npy")
            queue = ctx.Queue()
            proc = ctx.Process(target=_child, args=(name, tuple(args.shape), out, args, queue))
            load0 = os.getloadavg()[0]
            proc.start()
            info = queue.get()
            info["load"] = (load0, os.getloadavg()[0])
            proc.join()
            info["mask"] = np.load(out)
            if name == "grid":
                info["cells"] = np.load(out.replace(".npy", "_cells.npy"))
            results[name] = info
            print(f"# {name}: done in {info['wall']:.1f} s", file=sys.stderr)
    exact = results["exact"]["mask"]
    grid = _grid(*args.shape, args.vrange)
    from hmhs.examples.intersection import IntersectionParams

    vmin = IntersectionParams().vmin
    nodes = grid.nodes()
    phys = (nodes[..., 1] >= vmin) & (nodes[..., 3] >= vmin)
    e = exact & phys
    rows = []
    for name in methods:
        info = results[name]
        masks = [("", info["mask"])]
        if name == "grid":
            masks = [(" (node-level)", info["mask"]), (" (cell-level)", info["cells"])]
        for label, m in masks:
            m = m & phys
            union = np.count_nonzero(e | m)
            iou = np.count_nonzero(e & m) / union if union else 1.0
            miss = np.count_nonzero(e & ~m)
            cell = "cell" in label
            wall = info["wall_cells"] if cell else info["wall"]
            cpu = info["cpu_cells"] if cell else info["cpu"]
            rows.append(
                (name + label, wall, cpu, info["rss_mib"], int(m.sum()), iou, miss, miss / max(1, e.sum()))
            )
    shape = f"{args.shape[0]}x{args.shape[1]}x{args.shape[0]}x{args.shape[1]}"
    print(f"\nĈ_{{a,b,c}} of the intersection on a {shape} grid, p in {P_RANGE}, v in {args.vrange}")
    print(
        f"grid: dt={args.dt} s, substeps={args.substeps}, controls={args.controls}; "
        f"hj: accuracy={args.hj_accuracy}, horizon={args.horizon} s; {os.cpu_count()} CPUs"
    )
    print(f"scored nodes (v >= vmin): {int(phys.sum())}, exactly captured: {int(e.sum())}\n")
    print(
        f"| {'method':<22} | {'wall (s)':>8} | {'CPU (s)':>8} | {'peak RSS (MiB)':>14} | {'captured':>9} | "
        f"{'IoU vs exact':>12} | {'missed':>7} | {'missed %':>8} | {'load (start, end)':>17} |"
    )
    print(
        f"|{'-' * 24}|{'-' * 10}|{'-' * 10}|{'-' * 16}|{'-' * 11}|{'-' * 14}|{'-' * 9}|{'-' * 10}|{'-' * 19}|"
    )
    for name, wall, cpu, rss, count, iou, miss, share in rows:
        la = results[name.split(" ")[0]]["load"]
        print(
            f"| {name:<22} | {wall:8.2f} | {cpu:8.2f} | {rss:14.0f} | {count:9d} | {iou:12.4f} | {miss:7d} | "
            f"{100 * share:7.3f}% | {la[0]:7.2f}, {la[1]:7.2f} |"
        )
    if "hj" in results and "hj_affine" in results:
        diff = np.count_nonzero((results["hj"]["mask"] ^ results["hj_affine"]["mask"]) & phys)
        print(f"\nhj vs hj_affine (independent set-up): {diff} scored nodes differ")
    if "grid" in results:
        for other in ("hj", "hj_affine"):
            if other in results:
                ratio = results[other]["wall"] / results["grid"]["wall"]
                cratio = results[other]["cpu"] / results["grid"]["cpu"]
                print(
                    f"same-run ratio {other} / grid (node level): wall {ratio:.1f}x, CPU {cratio:.1f}x"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
