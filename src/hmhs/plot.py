"""Figures: Fig. 3-style capture-set snapshots and a closed-loop timeline (PNG, Agg backend).

Fig. 3 of the paper shows, at a few instants of a run, the conflict box [L1, U1] x [L2, U2] in
the (p1, p2) plane, the slices of Pre(q̂, Bad)_H (black solid) and Pre(q̂, Bad)_L (green dashed)
at the current speeds (v1, v2), and their intersection, the slice of the current capture set
Ĉ_q̂ (Prop. 15). :func:`plot_snapshots` draws the same panels from a recorded
``hmhs.simulate.SimulationResult``; the slices are evaluated with the capture sets' ``contains``
on a (p1, p2) grid. :func:`plot_timeline` draws positions, speeds, inputs (desired vs applied,
overrides marked) and the true mode against the estimate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, field_error


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _require_recorded(result: Any) -> None:
    if result.states is None:
        raise field_error(ConfigError, "result", "must be recorded (simulate(..., record=True))")


def default_instants(result: Any, episode: int = 0, count: int = 6) -> list[int]:
    """Sample indices worth a snapshot: start, each estimate switch, first override, crossings.

    Returns at most ``count`` distinct step indices in increasing order.
    """
    _require_recorded(result)
    dt, steps = result.dt, result.steps
    # in order of priority: start, estimate switches, first override, vehicle 1 entering and
    # leaving its conflict interval, last override
    picks: list[int] = [0]
    for t in result.estimate_switch_times[episode, 1:]:
        if np.isfinite(t):
            picks.append(round(t / dt))
    ov = np.flatnonzero(result.overridden[episode])
    if ov.size:
        picks.append(int(ov[0]))
    lo1, hi1 = result.extra["conflict1"]
    p1 = result.states[episode, :, 0]
    for k in (np.flatnonzero(p1 >= lo1), np.flatnonzero(p1 > hi1)):
        if k.size:
            picks.append(int(k[0]))
    if ov.size:
        picks.append(int(ov[-1]) + 1)
    chosen: list[int] = []
    for k in picks:
        k = min(max(k, 0), steps)
        if k not in chosen and len(chosen) < count:
            chosen.append(k)
    return sorted(chosen)


def plot_snapshots(
    result: Any,
    capture: Mapping[frozenset, Any],
    *,
    instants: Sequence[int] | None = None,
    episode: int = 0,
    grid: int = 241,
    extent: tuple[float, float, float, float] | None = None,
) -> Any:
    """Fig. 3-style panels at several sample instants of one episode.

    Parameters
    ----------
    result : SimulationResult
        A recorded run; ``result.extra`` holds ``conflict1``, ``conflict2`` and ``estimate_sets``.
    capture : Mapping[frozenset, OrderCaptureSet]
        Ĉ_q̂ per estimate, with ``pre_low`` / ``pre_high`` (Prop. 15).
    instants : sequence of int, optional
        Sample indices (default :func:`default_instants`).
    grid : int
        Grid nodes per axis of the (p1, p2) slice.
    extent : (p1_min, p1_max, p2_min, p2_max), optional
        Plot window (default: from 0 to 100 past the conflict box, widened to show the vehicles).

    Returns
    -------
    matplotlib.figure.Figure
        The application layer saves it (``hmhs.app.run``).
    """
    _require_recorded(result)
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    (l1, h1), (l2, h2) = result.extra["conflict1"], result.extra["conflict2"]
    sets = result.extra["estimate_sets"]
    ks = list(default_instants(result, episode) if instants is None else instants)
    if not ks:
        raise field_error(ConfigError, "instants", "must name at least one sample")
    for k in ks:
        if not 0 <= int(k) <= result.steps:
            raise field_error(ConfigError, "instants", f"must lie in [0, {result.steps}]", k)
    xs = result.states[episode]
    if extent is None:
        span = max(h1, h2) + 100.0
        lo = min(0.0, float(np.min(xs[ks][:, [0, 2]])) - 20.0)
        hi = max(span, float(np.max(xs[ks][:, [0, 2]])) + 20.0)
        extent = (lo, hi, lo, hi)
    g1 = np.linspace(extent[0], extent[1], grid)
    g2 = np.linspace(extent[2], extent[3], grid)
    P1, P2 = np.meshgrid(g1, g2)

    ncol = min(3, len(ks))
    nrow = int(np.ceil(len(ks) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 4.5 * nrow), squeeze=False)
    for ax in axes.flat[len(ks):]:
        ax.set_visible(False)
    for ax, k in zip(axes.flat, ks, strict=False):
        x = xs[k]
        q = sets[int(result.estimates[episode, k])]
        cap = capture[q]
        pts = np.column_stack([P1.ravel(), np.full(P1.size, x[1]), P2.ravel(), np.full(P1.size, x[3])])
        in_low = np.asarray(cap.pre_low.contains(pts), dtype=bool).reshape(P1.shape)
        in_high = np.asarray(cap.pre_high.contains(pts), dtype=bool).reshape(P1.shape)
        both = in_low & in_high
        widest = sets[0]
        if q != widest:
            # the capture set the supervisor would use without the estimator's information
            c0 = np.asarray(capture[widest].contains(pts), dtype=bool).reshape(P1.shape)
            if c0.any() and not c0.all():
                ax.contour(P1, P2, c0.astype(float), levels=[0.5], colors="0.3", linewidths=1.4,
                           linestyles=":")
        if both.any():
            ax.contourf(P1, P2, both.astype(float), levels=[0.5, 1.5], colors=["#9ecae1"], alpha=0.6)
        if in_high.any() and not in_high.all():
            ax.contour(P1, P2, in_high.astype(float), levels=[0.5], colors="k", linewidths=1.6)
        if in_low.any() and not in_low.all():
            ax.contour(
                P1, P2, in_low.astype(float), levels=[0.5], colors="tab:green", linewidths=1.6,
                linestyles="--",
            )
        ax.add_patch(Rectangle((l1, l2), h1 - l1, h2 - l2, fill=False, ec="red", lw=2))
        ax.plot(xs[: k + 1, 0], xs[: k + 1, 2], color="0.5", lw=0.8)
        captured = bool(result.in_capture[episode, k])
        ax.plot(x[0], x[2], "o", ms=8, mfc="red" if captured else "gold", mec="k")
        u_txt = ""
        if k < result.steps:
            u_txt = f", u={result.u_applied[episode, k]:+.2f}"
            if result.overridden[episode, k]:
                u_txt += " (override)"
        ax.set_title(
            f"t = {result.time[k]:.1f} s, q̂ = {result.estimate_names[int(result.estimates[episode, k])]}\n"
            f"v1 = {x[1]:.1f}, v2 = {x[3]:.1f} m/s{u_txt}",
            fontsize=10,
        )
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xlabel("p1 (m)")
        ax.set_ylabel("p2 (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    handles = [
        Patch(fc="none", ec="red", lw=2, label="Bad = [L1,U1]x[L2,U2]"),
        Line2D([], [], color="k", lw=1.6, label="Pre(q̂,Bad)_H slice"),
        Line2D([], [], color="tab:green", lw=1.6, ls="--", label="Pre(q̂,Bad)_L slice"),
        Patch(fc="#9ecae1", alpha=0.6, label="Ĉ_q̂ = Pre_L ∩ Pre_H"),
        Line2D([], [], color="0.3", lw=1.4, ls=":", label=f"Ĉ_{result.estimate_names[0]} (no estimator)"),
        Line2D([], [], marker="o", ls="", mfc="gold", mec="k", label="(p1,p2) outside Ĉ_q̂"),
        Line2D([], [], marker="o", ls="", mfc="red", mec="k", label="(p1,p2) in Ĉ_q̂"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.07 if nrow > 1 else 0.12, 1, 1))
    return fig


def plot_timeline(result: Any, *, episode: int = 0, title: str | None = None) -> Any:
    """Positions, speeds, inputs (desired vs applied, overrides) and mode vs estimate over time.

    ``title`` names the run (default: "supervised" / "no supervisor"). Returns the
    ``matplotlib.figure.Figure`` (the application layer saves it).
    """
    _require_recorded(result)
    plt = _pyplot()
    t = result.time
    ts = t[:-1]
    xs = result.states[episode]
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    ax = axes[0]
    (l1, h1), (l2, h2) = result.extra["conflict1"], result.extra["conflict2"]
    for col, (lo, hi), color, name in ((0, (l1, h1), "tab:blue", "p1 (vehicle 1)"),
                                       (2, (l2, h2), "tab:orange", "p2 (vehicle 2)")):
        ax.plot(t, xs[:, col], color=color, label=name)
        inside = np.where((xs[:, col] >= lo) & (xs[:, col] <= hi), xs[:, col], np.nan)
        ax.plot(t, inside, color=color, lw=5, alpha=0.5)  # in its conflict interval
    ax.axhspan(min(l1, l2), max(h1, h2), color="red", alpha=0.12, label="conflict interval")
    if result.collision[episode]:
        ax.axvline(result.collision_time[episode], color="red", ls=":", label="collision")
    ax.set_ylabel("position (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(
        f"{title or ('supervised' if result.supervised else 'no supervisor')}: collision="
        f"{bool(result.collision[episode])}, overrides={int(result.overrides[episode])}, "
        f"min separation={result.min_separation[episode]:.1f} m",
        fontsize=10,
    )

    ax = axes[1]
    ax.plot(t, xs[:, 1], label="v1")
    ax.plot(t, xs[:, 3], label="v2")
    ax.set_ylabel("speed (m/s)")
    ax.legend(loc="upper left", fontsize=8)

    ax = axes[2]
    ov = result.overridden[episode]
    # shade the overridden steps (contiguous runs) so short interventions stay visible
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ov.astype(np.int8), [0]])))
    for j, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(t[a], t[b], color="red", alpha=0.15, lw=0, label="override" if j == 0 else None)
    ax.step(ts, result.u_desired[episode], where="post", color="0.3", ls="--", label="desired u")
    ax.step(ts, result.u_applied[episode], where="post", color="tab:blue", label="applied u")
    u_lo, u_hi = result.extra.get("u_bounds", (None, None))
    if u_lo is not None:
        pad = 0.05 * (u_hi - u_lo)
        ax.set_ylim(u_lo - pad, u_hi + pad)
    ax.set_ylabel("input u")
    ax.legend(loc="lower right", fontsize=8)

    ax = axes[3]
    n_est = len(result.estimate_names)
    ax.step(t, result.estimates[episode], where="post", color="tab:purple", lw=2, label="estimate q̂")
    # true mode drawn on the estimate axis: mode m lies in the estimates whose set contains it
    sets = result.extra["estimate_sets"]
    mode_level = np.array(
        [max(j for j, q in enumerate(sets) if name in q) for name in result.mode_names], dtype=float
    )
    ax.step(ts, mode_level[result.modes[episode]], where="post", color="tab:orange", ls="--",
            label="true mode (smallest estimate containing it)")
    ax.set_yticks(range(n_est))
    ax.set_yticklabels(result.estimate_names)
    ax.set_ylim(-0.4, n_est - 0.6)
    for j, name in enumerate(result.mode_names[1:]):
        ts_sw = result.mode_switch_times[episode, j]
        if np.isfinite(ts_sw):
            ax.axvline(ts_sw, color="tab:orange", alpha=0.4, lw=0.8)
            ax.text(ts_sw, n_est - 0.7, f" -> {name}", color="tab:orange", fontsize=8, va="top")
    ax.set_ylabel("estimate")
    ax.set_xlabel("time (s)")
    ax.legend(loc="center right", fontsize=8)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig
