"""Campaign and falsification reports: a printed table, JSON files and comparison figures."""

from __future__ import annotations

import json
import math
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


def campaign_rows(metrics: Mapping[str, Any]) -> list[list[str]]:
    """Rows of the comparison table (one per supervisor; header first)."""
    header = [
        "supervisor", "collisions", "P(coll) 95% UB", "episodes overridden", "override steps",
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
            f"{m['override_episode_share']:.4f}",
            f"{m['override_step_share']:.5f}",
            f"{m['mean_abs_u_minus_ud']:.5f}",
            _fmt(m["clear_time_paired"]["mean"], 5),
            _fmt(m["min_separation"]["min"], 3),
            "-" if not e else f"{e['correct_step_share']:.6f}",
            "-" if not e else f"{e['mean_estimate_size']:.4f}",
            _fmt(sing, 3),
        ])
    return rows


def print_table(rows: list[list[str]], title: str | None = None) -> None:
    """Print rows (header first) as a rich table on stdout."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for h in rows[0]:
        table.add_column(h, overflow="fold")
    for r in rows[1:]:
        table.add_row(*r)
    Console(width=200).print(table)


def markdown_table(rows: list[list[str]]) -> str:
    """The same rows as a Markdown table."""
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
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
