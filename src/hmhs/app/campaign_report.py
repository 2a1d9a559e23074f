"""Campaign and falsification output (application layer): printed tables, JSON files, figures.

Moved from ``hmhs.campaign.report``: it prints and writes files, so it lives under the CLI with
the command bodies (:mod:`hmhs.app.evaluate`, :mod:`hmhs.app.falsify`, :mod:`hmhs.app.report`).
"""

from __future__ import annotations

import html
import math
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hmhs.app.output import json_text, save_figure, write_file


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
    return f"{share:.3f}" if not ci else f"{share:.3f} [{ci[0]:.3g}, {ci[1]:.3g}]"  # 0/n: [0, 0.000192]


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
        rows[0] = ["supervisor", "coll.", "P(coll) UB", "overr. episodes", "overr. steps",
                   "|u-ud|", "min sep (m)", "|q̂|"]
    return rows


#: The key printed under the compact table (``campaign_rows(..., compact=True)``).
COMPACT_KEY = (
    "coll.: collisions / episodes started outside the capture set; P(coll) UB: one-sided 95 % "
    "Clopper-Pearson bound; overr. episodes: share of episodes overridden (95 % Wilson interval in "
    "table.md); overr. steps: share of "
    "steps overridden; |u-ud|: mean |u - u_d| per step (m/s²); |q̂|: mean estimate size. "
    "All columns: table.md and metrics.json."
)


def _ci(c: Mapping[str, Any]) -> str:
    lo, hi = c["ci"]
    margin = f", margin ±{c['margin']:.2g}" if c.get("margin") else ""
    return (f"Δ = {c['mean_difference']:.3g}, {100 * c['confidence']:g} % CI [{lo:.3g}, {hi:.3g}]"
            f"{margin}, {c['episodes']} paired episodes")


def restrictiveness_lines(metrics: Mapping[str, Any]) -> list[str]:
    """The measured ordering with its uncertainty, in words (one line each).

    ``<`` between neighbours whose paired difference is significant, ``≈`` where the paired
    confidence interval contains 0 (not significant at this sample size) or lies within the
    margin of practical equivalence; then each ordering check of the paper (``holds`` /
    ``equivalent`` / ``contradicted`` / ``not significant``) with its interval and margin.
    """
    order = metrics["restrictiveness_order"]
    if not order:
        return []
    steps = metrics.get("restrictiveness") or []
    text = order[0]
    for s in steps:
        text += (" < " if s["status"] == "holds"
                 else " ≈ " if s["status"] in ("not significant", "equivalent") else " > ") + s["higher"]
    lines = [f"restrictiveness (mean |u-ud|, ascending): {text}"]
    if any(s["status"] != "holds" for s in steps):
        n = steps[0]["episodes"]
        lines.append(textwrap.fill(
            f"≈: paired difference not significant at {100 * steps[0]['confidence']:g} % with {n} "
            "episodes, or within the margin of practical equivalence", width=100,
            initial_indent="  ", subsequent_indent="    "))
    if metrics.get("ordering_checks"):
        lines.append(textwrap.fill(
            "the paper's orderings hold per state; per episode a difference within the margin "
            "(5 % of the reference's mean) is no evidence against them", width=100,
            initial_indent="  ", subsequent_indent="    "))
    for name, c in (metrics.get("ordering_checks") or {}).items():
        lines.append(textwrap.fill(f"check {name}: {c['status']} ({_ci(c)})", width=100,
                                   initial_indent="  ", subsequent_indent="    "))
    rss = metrics.get("rss_comparison")
    if rss:
        c = rss.get("collisions") or {}
        lines.append(textwrap.fill(
            f"claim '{rss['claim']}': {rss['status']}"
            + (f" (collisions: estimator {c['estimator']}, rss {c['rss']} of {c['episodes']}; "
               f"rss only {c['rss_only']}, estimator only {c['estimator_only']})" if c else ""),
            width=100, initial_indent="  ", subsequent_indent="    "))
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
    """The same rows as a Markdown table (a cell's ``|``, ``<``, ``>``, ``&`` and line breaks
    escaped: a value cannot end its row, start another or open an HTML tag)."""
    def cell(c: Any) -> str:
        text = html.escape(" ".join(str(c).splitlines()), quote=False)
        return text.replace("|", "\\|")  # | inside a cell: \|

    def cells(r: list[str]) -> str:
        return "| " + " | ".join(cell(c) for c in r) + " |"

    lines = [cells(rows[0]), "|" + "---|" * len(rows[0])] + [cells(r) for r in rows[1:]]
    return "\n".join(lines)


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (:func:`hmhs.app.output.json_text`: NaN/inf as null)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_file(path, json_text(data) + "\n")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS: dict[str, str] = {
    "none": "tab:gray", "unaware": "tab:orange", "estimator": "tab:blue",
    "set-membership": "tab:green", "oracle": "tab:purple", "rss": "tab:red",
}


#: Plain-words description of each supervisor, for legends.
LABELS: dict[str, str] = {
    "none": "none (driver alone)",
    "unaware": "unaware (estimate fixed at {a,b,c})",
    "estimator": "estimator (paper, Sec. VIII)",
    "set-membership": "set-membership (exact Def. 7)",
    "oracle": "oracle (true mode known)",
    "rss": "rss (Responsibility-Sensitive Safety, no intent)",
}


def campaign_figures(result: Any, out: Path) -> list[Path]:
    """Comparison figures of a campaign: override rates, separation histograms, time to singleton."""
    plt = _pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    per = result.metrics["supervisors"]
    names = list(per)
    n_ep = result.spec.episodes
    paths: list[Path] = []

    # --- restrictiveness: bars with their values (and 95 % intervals where they are binomial)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    x = np.arange(len(names))
    for ax, key, label in zip(
        axes,
        ("override_episode_share", "override_step_share", "mean_abs_u_minus_ud"),
        ("share of episodes with an override", "share of overridden steps",
         "mean |u − u_d| per step (m/s²)"),
        strict=True,
    ):
        vals = np.array([per[n][key] for n in names], dtype=float)
        tops = vals.copy()  # where the value labels go: above the bar or its interval
        ax.bar(x, vals, color=[COLORS.get(n, "tab:blue") for n in names])
        if key == "override_episode_share":
            ci = np.array([per[n].get("override_episode_share_ci95") or [v, v]
                           for n, v in zip(names, vals, strict=True)])
            err = np.clip([vals - ci[:, 0], ci[:, 1] - vals], 0.0, None)  # rounding: never < 0
            ax.errorbar(x, vals, yerr=err, fmt="none", ecolor="k", capsize=4, lw=1)
            label += "\n(whiskers: 95 % Wilson interval)"
            tops = np.maximum(vals, ci[:, 1])
        for xi, v, top in zip(x, vals, tops, strict=True):
            ax.annotate(f"{v:.4g}", (xi, top), xytext=(0, 2), textcoords="offset points",
                        ha="center", va="bottom", fontsize=8)
        ax.set_title(label, fontsize=10)
        ax.set_xticks(x, names, rotation=25, ha="right")
        ax.margins(y=0.15)
    steps = result.metrics.get("restrictiveness") or []
    words = {"not significant": "not significant", "equivalent": "within the margin of equivalence",
             "contradicted": "reversed"}
    groups = {w: [f"{s['lower']} vs {s['higher']}" for s in steps if s["status"] == st]
              for st, w in words.items()}
    parts = [f"{w}: " + "; ".join(pairs) for w, pairs in groups.items() if pairs]
    note = ("mean |u − u_d|, paired 95 % intervals (metrics.json): " + "; ".join(parts) if parts else
            "every neighbour in the |u − u_d| ordering differs significantly (paired 95 % intervals)")
    fig.suptitle(f"Restrictiveness on the same {n_ep} episodes (seed {result.spec.seed})\n{note}",
                 fontsize=10)
    fig.tight_layout()
    paths.append(save_figure(fig, out / "override_rate.png"))

    # --- separations: one panel per supervisor (identical distributions would hide each other)
    safe = result.episode["safe_start"]
    lo_clip, hi_clip = -5.0, 100.0
    bins = np.concatenate([[lo_clip], np.linspace(0.0, hi_clip, 51)])
    fig, axes = plt.subplots(len(names), 1, figsize=(7.5, 1.3 + 1.25 * len(names)), sharex=True,
                             sharey=True, squeeze=False)
    for ax, n in zip(axes[:, 0], names, strict=True):
        s = result.results[n]["min_separation"][safe]
        coll = int(np.sum(s <= 0))
        ax.hist(np.clip(s, lo_clip, hi_clip - 1e-9), bins=bins, color=COLORS.get(n, "tab:blue"),
                alpha=0.85)
        ax.axvspan(lo_clip, 0.0, color="tab:red", alpha=0.12, lw=0)
        ax.set_yscale("log")
        ax.text(0.99, 0.9, f"{LABELS.get(n, n)}: {coll} of {s.size} collide (separation ≤ 0)",
                transform=ax.transAxes, ha="right", va="top", fontsize=8)
        ax.set_ylabel("episodes", fontsize=8)
    axes[-1, 0].set_xlabel("minimum separation over the episode (m, L∞ distance to the conflict box);"
                           " red band: collision;\nthe last bin also holds every separation ≥ 100 m,"
                           " the first every one ≤ −5 m")
    fig.suptitle(f"Minimum separation, {int(np.sum(safe))} episodes from outside the capture set",
                 fontsize=10)
    fig.tight_layout()
    paths.append(save_figure(fig, out / "separation_hist.png"))

    # --- time to singleton: cumulative share; supervisors whose estimate never becomes {b} are
    # named in the caption instead of the legend (they have no curve)
    fig, ax = plt.subplots(figsize=(7.5, 4.3))
    never: list[str] = []
    styles = ["-", "--", ":", "-."]
    k = 0
    for n in names:
        if per[n]["estimator"] is None:
            continue
        r = result.results[n]
        reached = np.isfinite(r["b_time"])
        if reached.sum() == 0:
            continue
        delay = (r["singleton_time"] - r["b_time"])[reached]
        delay = np.sort(delay[np.isfinite(delay)])
        if delay.size == 0:
            never.append(n)
            continue
        frac = np.arange(1, delay.size + 1) / reached.sum()
        ax.step(np.r_[0.0, delay], np.r_[0.0, frac], where="post", color=COLORS.get(n),
                ls=styles[k % len(styles)], lw=1.8, label=f"{LABELS.get(n, n)}: {frac[-1]:.0%} reach {{b}}")
        k += 1
    ax.set_xlabel("time from the true switch to b until the estimate is {b} (s, symlog)")
    ax.set_ylabel("share of the episodes whose\nmode reaches b (cumulative)")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_ylim(0.0, 1.02)
    ax.grid(alpha=0.3)
    if k:
        ax.legend(fontsize=8, loc="lower right")
    ax.set_title("How fast each estimator isolates the braking mode b after the driver switches "
                 "to it", fontsize=10)
    if never:
        fig.text(0.01, 0.01, "No curve (the estimate never becomes {b}): "
                 + ", ".join(LABELS.get(n, n) for n in never), fontsize=8, color="0.3")
    fig.tight_layout(rect=(0, 0.05 if never else 0, 1, 1))
    paths.append(save_figure(fig, out / "time_to_singleton.png"))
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
    """Dot plot of each search: the smallest separation found, or the collision it found.

    One row per search (supervisor and real disturbance bound); the right-hand column says what
    the search found in words, and which rows are negative controls (expected to collide).
    """
    plt = _pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n = len(results)
    fig, ax = plt.subplots(figsize=(10, 1.4 + 0.42 * n))
    y = np.arange(n)[::-1].astype(float)
    best = [max(float(r["best_objective"]), 0.0) for r in results]
    top = max([b for b in best if b > 0] + [0.01])
    texts, colors = [], []
    for yi, r, b in zip(y, results, best, strict=True):
        control = r["supervisor"] == "none" or r["disturbance_scale"] > 1.0
        if r["found"]:
            ax.plot(0.0, yi, "X", color="tab:red", ms=9)
            texts.append(f"collision: {r['collisions']} of {r['evaluations']} evaluations, first #"
                         f"{r['first_collision_evaluation']}")
        else:
            ax.hlines(yi, 0.0, b, color="tab:green", lw=2)
            ax.plot(b, yi, "o", color="tab:green", ms=8)
            texts.append(f"no collision in {r['evaluations']} evaluations, closest "
                         f"{r['best_objective']:.3g} m")
        texts[-1] += " (negative control)" if control else ""
        colors.append("tab:red" if r["found"] else "black")
    ax.set_yticks(y, [f"{r['supervisor']}, d = {r['disturbance_scale']:g} × d̄" for r in results])
    ax.set_xscale("symlog", linthresh=max(top / 10, 1e-4))
    ax.set_xlim(-top / 20, top * 4)
    ax.set_ylim(-0.6, n - 0.4)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.grid(axis="x", alpha=0.3)
    ax.set_xlabel("smallest separation found (m, L∞ distance to the conflict box; 0 = collision)")
    ax.set_title("Falsification: green dot = no collision found (closest approach), red ✕ = collision "
                 "found", fontsize=9)
    right = ax.twinx()  # the verdicts as a second column of labels, kept inside the figure
    right.set_ylim(ax.get_ylim())
    right.set_yticks(y, texts, fontsize=8)
    for lab, c in zip(right.get_yticklabels(), colors, strict=True):
        lab.set_color(c)
    right.tick_params(axis="y", length=0)
    fig.tight_layout()
    return save_figure(fig, out / "falsification.png")
