"""Body of ``hmhs figure example3``: Fig. 2 of the paper (Example 3) as two PNG files.

The sets come from ``hmhs.examples.example3`` (grid Pre for the Def. 17 reading, analytic cones
for the paper's reading); this module draws and writes them, with a progress bar over the four
panels (the grid panels take most of the ~30 s).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hmhs.app.output import output_folder, save_figure
from hmhs.app.runs import record_run, recorded
from hmhs.errors import ConfigError, field_error

FIGURES: tuple[str, ...] = ("example3",)
#: Colours of the three set layers: (estimate, colour map, plain-words label).
_LAYERS: tuple[tuple[str, str, str], ...] = (
    ("qo", "Greys", "Pre(q̂o, Bad): either mode, switching (the estimator's set)"),
    ("q1", "Reds", "Pre(q1, Bad): mode q1 known"),
    ("q2", "Blues", "Pre(q2, Bad): mode q2 known"),
)


@recorded("figure")
def figure(name: str, out: str, u_min: float = 0.05, *, progress: bool = True,
           settings: Any = None) -> list[Path]:
    """Reproduce Fig. 2: ``fig2.png`` (Def. 17 reading, grid sets and analytic boundaries) and
    ``fig2_paper_reading.png`` (u uncontrolled, analytic). Returns the written paths.

    ``name`` and ``u_min`` (in (0, 1]) and the output folder are checked before any set is
    computed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from hmhs.examples import example3 as ex

    if name not in FIGURES:
        raise field_error(ConfigError, "example", f"must be one of {list(FIGURES)}", name)
    # u_min = 0 lets the flow stop (eq. (5) collapses to Bad): not the figure of the paper
    if isinstance(u_min, bool) or not isinstance(u_min, int | float) or not 0.0 < u_min <= 1.0:
        raise field_error(ConfigError, "--u-min", "must be in (0, 1]", u_min)
    folder = output_folder(out)
    settings = ex.grid_settings() if settings is None else settings
    record_run(folder, {"figure": name, "u_min": u_min, "grid": settings})
    g = settings.grid
    xs, ys = g.axes
    extent = (xs[0], xs[-1], ys[0], ys[-1])
    keys = {"q1": ex.Q1, "q2": ex.Q2, "qo": ex.QO}
    paths = []
    bar = Progress(TextColumn("Example 3 panels"), BarColumn(), MofNCompleteColumn(),
                   TimeElapsedColumn(), disable=not progress, transient=False)
    with bar:
        job = bar.add_task("panels", total=2 * len(ex.VARIANTS))
        bar.console.print(CONSERVATISM_KEY, soft_wrap=True)
        for reading, fname in (("control", "fig2.png"), ("uncontrolled", "fig2_paper_reading.png")):
            fig, axes = plt.subplots(1, 2, figsize=(11, 6.0), constrained_layout=True)
            for ax, variant in zip(axes, ex.VARIANTS, strict=True):
                if reading == "control":
                    pairs = ex.grid_pre_pairs(variant, u_min, reading, settings)
                    sets = {q: nodes for q, (_, nodes) in pairs.items()}
                    masks = {k: sets[q].mask.T for k, q in keys.items()}
                    c_sets = (sets[ex.Q1], sets[ex.Q2])
                    for k, q in keys.items():
                        line = _conservatism_line(variant, k, *pairs[q], g, ex.BAD)
                        bar.console.print(line, soft_wrap=True)
                else:
                    nodes = g.nodes()
                    masks = {k: ex.analytic_pre(q, variant, u_min, reading).contains(nodes).T
                             for k, q in keys.items()}
                    c_sets = None
                # Pre(q̂o) grey underneath, Pre(q1) red and Pre(q2) blue translucent on top
                for key, cmap, _ in _LAYERS:
                    level, vmax, alpha = (0.15, 1.0, None) if key == "qo" else (1.0, 1.6, 0.55)
                    ax.imshow(np.where(masks[key], level, np.nan), origin="lower", extent=extent,
                              cmap=cmap, vmin=0, vmax=vmax, alpha=alpha, interpolation="nearest")
                ax.add_patch(plt.Rectangle((1, 1), 1, 1, fill=False, lw=2, color="k"))
                w = ex.find_witness(variant, u_min, reading, g, c_sets)
                if w is not None:
                    ax.plot(*w, "k*", ms=12)
                    ax.annotate(r"$x_o$", w, textcoords="offset points", xytext=(6, 6))
                label = "eq. (5)" if variant == "eq5" else "eq. (6), d in [0, 1]"
                verdict = "C ≠ Ĉ" if w is not None else "C = Ĉ"
                ax.set_title(f"{label}: {verdict}")
                ax.set_xlabel("x1")
                ax.set_ylabel("x2")
                ax.set_xlim(extent[0], extent[1])
                ax.set_ylim(extent[2], extent[3])
                bar.advance(job)
            src = "grid (node level)" if reading == "control" else "analytic"
            fig.suptitle(f"Example 3, u in [{u_min}, 1] ({reading} reading, {src})")
            cm = plt.get_cmap
            handles = [
                Patch(fc=cm("Greys")(0.15), ec="0.6", label=_LAYERS[0][2]),
                Patch(fc=cm("Reds")(1 / 1.6), alpha=0.55, label=_LAYERS[1][2]),
                Patch(fc=cm("Blues")(1 / 1.6), alpha=0.55, label=_LAYERS[2][2]),
                Patch(fc="#8e8ea5", label="in both per-mode sets (red over blue)"),
                Patch(fc="none", ec="k", lw=2, label="Bad = [1, 2] x [1, 2]"),
                plt.Line2D([], [], marker="*", color="k", ls="", ms=10,
                           label="x_o: in Ĉ (estimator) but in neither per-mode set"),
            ]
            fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=9, frameon=False)
            paths.append(save_figure(fig, folder / fname))
    return paths


def _conservatism_line(variant: str, label: str, cells: Any, nodes: Any, grid: Any, bad: Any) -> str:
    """One console line: how much of a grid set hangs on the grid (hmhs.pre.grid.conservatism)."""
    from hmhs.pre.grid import conservatism, target_cells

    c = conservatism(cells, nodes, target_cells(bad, grid))
    return (
        f"{variant} Pre({label}, Bad): {c['captured']} cells besides Bad, {c['freed']} "
        f"({c['freed_share']:.0%}) freed at the node, {c['band']} ({c['band_share']:.0%}) in the band"
    )


#: Printed once before the per-set lines of :func:`_conservatism_line`.
CONSERVATISM_KEY = (
    "grid sets, how much hangs on the grid: 'freed' = captured cells whose node the node "
    "refinement proves safe (the figure shows the refined set); 'band' = captured cells next "
    "to a safe cell (a finer grid may change them). Neither bounds drift deep inside a set."
)
