"""Draw the house: hmhs's modules in groups, by tier, with the imports between the groups.

The groups and tiers are read from the sources (``tests/test_layering.py``'s import graph and
tiers), so the figure shows the code as it is::

    python tools/draw_architecture.py docs/img/architecture.png
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.test_layering import import_graph  # noqa: E402

#: (row, group, module prefixes, one-line role); rows from the bottom (0) up. A module belongs to
#: the first group with a matching prefix.
GROUPS: tuple[tuple[int, str, tuple[str, ...], str], ...] = (
    (0, "basics", ("hmhs.errors", "hmhs.tolerances", "hmhs._jit", "hmhs.safeio", "hmhs.geometry"),
     "errors, tolerances, JIT cache, safe I/O, geometry"),
    (0, "sets", ("hmhs.sets",), "Box, BoxUnion, GridSet"),
    (1, "model", ("hmhs.model", "hmhs.kinematics", "hmhs.detection", "hmhs.estimator",
                  "hmhs.measurement", "hmhs.monitor", "hmhs.set_membership"),
     "H (Def. 1-4), estimators, sensing"),
    (1, "pre", ("hmhs.pre",), "Pre: Prop. 15, grid, interval"),
    (2, "capture", ("hmhs.capture", "hmhs.assumptions"), "Alg. 1, Lemma 1, Thm. 5"),
    (2, "supervisor", ("hmhs.supervisor",), "decisions (eq. (3)-(4)), plans"),
    (3, "scene", ("hmhs.scene", "hmhs.system_loop", "hmhs.simulate"), "the model, the closed loop"),
    (3, "plot", ("hmhs.plot",), "figures"),
    (4, "campaign", ("hmhs.campaign", "hmhs.provenance"), "campaigns, falsifier, store"),
    (5, "integrations", ("hmhs.integrations",), "sumo, gym, rss, commonroad"),
    (5, "config", ("hmhs.config",), "TOML files -> scenes"),
    (6, "shipped models", ("hmhs.examples", "hmhs.scenes"), "the paper's, four-way, random"),
    (7, "application", ("hmhs.app", "hmhs.cli", "hmhs.__main__"), "CLI, outputs, reports"),
)


def group_of(module: str) -> str | None:
    for _, name, prefixes, _ in GROUPS:
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return name
    return None


def main(out: str) -> None:
    graph = import_graph()
    members = Counter(group_of(m) for m in graph if m != "hmhs")
    missing = sorted(m for m in graph if m != "hmhs" and group_of(m) is None)
    if missing:
        raise SystemExit(f"modules in no group: {missing}")
    edges = Counter()
    for a, targets in graph.items():
        for b in targets:
            ga, gb = group_of(a), group_of(b)
            if a != "hmhs" and b != "hmhs" and ga != gb:
                edges[(ga, gb)] += 1
    rows: dict[int, list[str]] = {}
    for row, name, _, _ in GROUPS:
        rows.setdefault(row, []).append(name)
    pos, w, h = {}, 2.6, 0.62
    for row, names in rows.items():
        for k, name in enumerate(names):
            pos[name] = ((k - (len(names) - 1) / 2) * 3.4, row * 1.25)
    fig, ax = plt.subplots(figsize=(9.5, 10.5))
    for (ga, gb), n in sorted(edges.items()):
        (xa, ya), (xb, yb) = pos[ga], pos[gb]
        same_row = abs(ya - yb) < 1e-9
        arrow = FancyArrowPatch((xa, ya - (0 if same_row else h / 2)), (xb, yb + (0 if same_row else h / 2)),
                                arrowstyle="-|>", mutation_scale=9, lw=0.4 + 0.2 * min(n, 8) ** 0.5,
                                color="0.5", alpha=0.6, shrinkA=2, shrinkB=2,
                                connectionstyle="arc3,rad=0.0" if not same_row else "arc3,rad=0.3")
        ax.add_patch(arrow)
    roles = {name: role for _, name, _, role in GROUPS}
    for name, (x, y) in pos.items():
        core = y < 4 * 1.25
        box = FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.03",
                             fc="#dbe9f6" if core else "#f3e3cf", ec="0.3", lw=0.8, zorder=3)
        ax.add_patch(box)
        ax.text(x, y + 0.1, f"{name} ({members[name]})", ha="center", va="center", fontsize=9.5,
                weight="bold", zorder=4)
        ax.text(x, y - 0.15, roles[name], ha="center", va="center", fontsize=7.5, zorder=4)
    ax.set_xlim(-5.5, 5.5)
    ax.set_ylim(-0.7, 7 * 1.25 + 0.7)
    ax.axis("off")
    ax.set_title("hmhs: module groups (number of modules) and the imports between them\n"
                 "arrows point from the importing group to the imported one; every arrow points down "
                 "or sideways\nblue: the library core; orange: the layers above it",
                 fontsize=9.5)
    fig.tight_layout()
    fig.savefig(out, dpi=130)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/img/architecture.png")
