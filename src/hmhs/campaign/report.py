"""Campaign and falsification reports: a printed table, JSON files and comparison figures."""

from __future__ import annotations

import json
import math
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def _share_ci(share: float, ci: list[float] | None) -> str:
    return f"{share:.3f}" if not ci else f"{share:.3f} ({ci[0]:.3f}-{ci[1]:.3f})"


def campaign_rows(metrics: Mapping[str, Any], compact: bool = False) -> list[list[str]]:
    """Rows of the comparison table (one per supervisor; header first).

    ``compact``: the columns printed on a terminal (fits 100 columns; the key is
    :data:`COMPACT_KEY`); otherwise every column (``table.md``, the report page).
    """
    header = [
        "supervisor", "collisions", "P(coll) 95% UB", "episodes overridden (95% CI)", "override steps",
        "mean |u-ud|", "clear time, paired mean (s)", "min sep (m)", "est. correct", "mean |q̂|",
        "singleton delay median (s)",
    ]
    rows = [header]
    for name, m in metrics["supervisors"].items():
        e = m["estimator"] or {}
        sing = (e.get("time_to_singleton_after_b") or {}).get("median")
        rows.append([
            name,
            f"{m['collisions']}/{m['safe_start_episodes']}",
            _fmt(m["collision_rate_upper95"], 3),
            _share_ci(m["override_episode_share"], m.get("override_episode_share_ci95")),
            f"{m['override_step_share']:.5f}",
            f"{m['mean_abs_u_minus_ud']:.5f}",
            _fmt(m["clear_time_paired"]["mean"], 5),
            _fmt(m["min_separation"]["min"], 3),
            "-" if not e else f"{e['correct_step_share']:.6f}",
            "-" if not e else f"{e['mean_estimate_size']:.4f}",
            _fmt(sing, 3),
        ])
    if compact:
        keep = [0, 1, 2, 3, 4, 5, 7, 9]
        rows = [[r[i] for i in keep] for r in rows]
        for r, m in zip(rows[1:], metrics["supervisors"].values(), strict=True):
            r[3] = f"{m['override_episode_share']:.3f}"  # its interval: table.md
        rows[0] = ["supervisor", "coll.", "P(coll) UB", "overridden episodes", "overr. steps",
                   "|u-ud|", "min sep (m)", "|q̂|"]
    return rows


#: The key printed under the compact table (``campaign_rows(..., compact=True)``).
COMPACT_KEY = (
    "coll.: collisions / episodes started outside the capture set; P(coll) UB: one-sided 95 % "
    "Clopper-Pearson bound; overridden episodes: share (95 % Wilson interval in table.md); overr. steps: "
    "share of "
    "steps overridden; |u-ud|: mean |u - u_d| per step (m/s²); |q̂|: mean estimate size. "
    "All columns: table.md and metrics.json."
)


def _ci(c: Mapping[str, Any]) -> str:
    lo, hi = c["ci"]
    return (f"Δ = {c['mean_difference']:.3g}, {100 * c['confidence']:g} % CI [{lo:.3g}, {hi:.3g}], "
            f"{c['episodes']} paired episodes")


def restrictiveness_lines(metrics: Mapping[str, Any]) -> list[str]:
    """The measured ordering with its uncertainty, in words (one line each).

    ``<`` between neighbours whose paired difference is significant, ``≈`` where the paired
    confidence interval contains 0 (not significant at this sample size); then each ordering
    check of the paper (``holds`` / ``contradicted`` / ``not significant``) with its interval.
    """
    order = metrics["restrictiveness_order"]
    if not order:
        return []
    steps = metrics.get("restrictiveness") or []
    text = order[0]
    for s in steps:
        text += (" < " if s["status"] == "holds" else " ≈ " if s["status"] == "not significant"
                 else " > ") + s["higher"]
    lines = [f"restrictiveness (mean |u-ud|, ascending): {text}"]
    if any(s["status"] != "holds" for s in steps):
        n = steps[0]["episodes"]
        lines.append(f"  ≈: paired difference not significant at {100 * steps[0]['confidence']:g} % "
                     f"with {n} episodes (more episodes may separate them)")
    for name, c in (metrics.get("ordering_checks") or {}).items():
        lines.append(textwrap.fill(f"check {name}: {c['status']} ({_ci(c)})", width=100,
                                   initial_indent="  ", subsequent_indent="    "))
    return lines


def print_table(rows: list[list[str]], title: str | None = None, caption: str | None = None,
                width: int = 100) -> None:
    """Print rows (header first) as a rich table on stdout, at most ``width`` columns wide."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, caption=caption, caption_justify="left")
    for i, h in enumerate(rows[0]):
        table.add_column(h, overflow="fold", no_wrap=i == 0)  # names whole, numbers fold
    for r in rows[1:]:
        table.add_row(*r)
    Console(width=width).print(table)


def markdown_table(rows: list[list[str]]) -> str:
    """The same rows as a Markdown table."""
    def cells(r: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in r) + " |"  # | inside a cell: \|

    lines = [cells(rows[0]), "|" + "---|" * len(rows[0])] + [cells(r) for r in rows[1:]]
    return "\n".join(lines)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (NaN/inf written as null)."""

    def clean(o: Any) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        return o

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(clean(data), indent=2, default=_json_default) + "\n")
    return path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS: dict[str, str] = {
    "none": "tab:gray", "unaware": "tab:orange", "estimator": "tab:blue",
    "set-membership": "tab:green", "oracle": "tab:purple",
}


def campaign_figures(result: Any, out: Path) -> list[Path]:
    """Comparison figures of a campaign: override rates, separation histograms, time to singleton."""
    plt = _pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    per = result.metrics["supervisors"]
    names = list(per)
    paths: list[Path] = []

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, label in zip(
        axes,
        ("override_episode_share", "override_step_share", "mean_abs_u_minus_ud"),
        ("episodes with an override", "share of overridden steps", "mean |u − u_d|"),
        strict=True,
    ):
        ax.bar(names, [per[n][key] for n in names], color=[COLORS.get(n, "tab:blue") for n in names])
        ax.set_title(label)
        ax.tick_params(axis="x", rotation=30)
    fig.suptitle(f"Restrictiveness, {result.spec.episodes} episodes (seed {result.spec.seed})")
    fig.tight_layout()
    paths.append(out / "override_rate.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    safe = result.episode["safe_start"]
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(0.0, 100.0, 81)
    for n in names:
        s = result.results[n]["min_separation"][safe]
        coll = int(np.sum(s <= 0))
        ax.hist(np.clip(s, -5.0, 100.0), bins=np.concatenate([[-5.0], bins]), histtype="step",
                label=f"{n} ({coll} <= 0)", color=COLORS.get(n))
    ax.set_yscale("log")
    ax.set_xlabel("minimum separation (m, L∞ distance to the conflict box; clipped to 100)")
    ax.set_ylabel("episodes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "separation_hist.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    plotted = False
    for n in names:
        if n == "none" or per[n]["estimator"] is None:
            continue
        r = result.results[n]
        reached = np.isfinite(r["b_time"])
        delay = (r["singleton_time"] - r["b_time"])[reached]
        delay = np.sort(delay[np.isfinite(delay)])
        if reached.sum() == 0:
            continue
        frac = np.arange(1, delay.size + 1) / reached.sum()
        ax.step(delay, frac, where="post", label=n, color=COLORS.get(n))
        plotted = True
    ax.set_xlabel("time from the switch to b until the estimate is {b} (s)")
    ax.set_ylabel("share of episodes that reach b")
    ax.set_xscale("symlog", linthresh=0.1)
    if plotted:
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "time_to_singleton.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def falsification_rows(results: list[dict[str, Any]]) -> list[list[str]]:
    """Rows of the falsification table (header first)."""
    rows = [["supervisor", "d scale", "evaluations", "collisions", "first collision (eval)",
             "first collision (s)", "best objective (m)", "seconds"]]
    for r in results:
        rows.append([
            r["supervisor"], _fmt(r["disturbance_scale"], 3), str(r["evaluations"]), str(r["collisions"]),
            _fmt(r["first_collision_evaluation"]), _fmt(r["first_collision_seconds"], 3),
            _fmt(r["best_objective"], 4), _fmt(r["seconds"], 3),
        ])
    return rows


def falsification_figure(results: list[dict[str, Any]], out: Path) -> Path:
    """Bar chart of the best objective (min separation found) per search."""
    plt = _pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    labels = [f"{r['supervisor']}\n×{r['disturbance_scale']:g}" for r in results]
    vals = [r["best_objective"] for r in results]
    ax.bar(labels, vals, color=["tab:red" if r["found"] else "tab:green" for r in results])
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylabel("smallest separation found (m; −1 = collision)")
    fig.tight_layout()
    path = out / "falsification.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
