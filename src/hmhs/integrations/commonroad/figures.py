"""Figures of a take-over episode on the real map (functions return matplotlib Figures).

Examples
--------
>>> from hmhs.integrations.commonroad import figures
>>> callable(figures.takeover_figure)
True
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmhs.geometry import rectangle_corners

__all__ = ["takeover_figure"]


def takeover_figure(rec: Any, episode: Any, *, title: str | None = None) -> Any:
    """The map (lanelets), the ego's driven path coloured by override, its conflict zones, the
    recorded vehicles at three instants, the collision if any; right: the ego's speed against the
    recorded driver's, overridden steps shaded. ``episode`` must be run with ``record=True``."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    tr = episode.trace
    sc = rec.scenario
    ego = rec.tracks[episode.ego]
    path = rec.paths[episode.ego]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.5, 1]})
    for ln in sc.lanelets:
        ax.add_patch(Polygon(np.vstack([ln.left, ln.right[::-1]]), closed=True, facecolor="0.92",
                             edgecolor="0.75", lw=0.5))
    xy = np.asarray(tr["xy"]).reshape(-1, 2)
    over = np.asarray(tr["overridden"], dtype=bool)
    lo = np.vstack([xy.min(0), path.points.min(0)]).min(0) - 25.0
    hi = np.vstack([xy.max(0), path.points.max(0)]).max(0) + 25.0
    ax.plot(path.points[:, 0], path.points[:, 1], color="tab:blue", lw=1, ls=":", label="ego's path")
    for a in sorted({a for (e, a) in rec.zones if e == episode.ego}):
        for z in rec.zones[(episode.ego, a)]:
            seg = path.pose(np.linspace(max(z.ego[0], 0.0), min(z.ego[1], path.length), 20))[0]
            ax.plot(seg[:, 0], seg[:, 1], color="tab:orange", lw=6, alpha=0.35, solid_capstyle="butt")
    ax.plot([], [], color="tab:orange", lw=6, alpha=0.35, label="conflict zones on the ego's path")
    ax.scatter(xy[~over, 0], xy[~over, 1], s=8, color="tab:blue", label="ego (desired input)")
    ax.scatter(xy[over, 0], xy[over, 1], s=14, color="tab:red", label="ego, supervisor overrode")
    n = len(tr["t"])
    picks = sorted({0, n // 2, n - 1}) if n else []
    colours = ["#1b9e77", "#d95f02", "#7570b3"]
    for shade, i in zip(colours[:len(picks)], picks, strict=True):
        k = int(tr["first_step"]) + i
        for t in sc.tracks:
            if t.id == episode.ego or not t.first <= k <= t.last:
                continue
            j = k - t.first
            if np.any(t.xy[j] < lo) or np.any(t.xy[j] > hi):
                continue
            c = rectangle_corners(t.xy[j], np.array(t.heading[j]), t.length, t.width, t.length / 2)
            ax.add_patch(Polygon(c, closed=True, facecolor="none" if t.is_vehicle else shade,
                                 edgecolor=shade, lw=1.3))
        c = rectangle_corners(xy[i], np.array(tr["h"][i]), ego.length, ego.width, ego.length / 2)
        ax.add_patch(Polygon(c, closed=True, facecolor=shade, alpha=0.8, edgecolor="k"))
        ax.annotate(f"ego, t = {tr['t'][i]:.1f} s", xy[i], xytext=(-8, 8), textcoords="offset points",
                    fontsize=8, color=shade, fontweight="bold", ha="right")
        ax.plot([], [], color=shade, lw=1.3, label=f"recorded obstacles at t = {tr['t'][i]:.1f} s "
                                                   "(filled: pedestrians, cyclists)")
    if episode.collision:
        ax.scatter(*xy[-1], marker="*", s=300, color="gold", edgecolor="k", zorder=5,
                   label=f"collision: {episode.collision_class}")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, loc="upper left", framealpha=0.9)
    ax.set_title(title or f"{sc.name}: recorded car {episode.ego} taken over", fontsize=10)
    t = np.asarray(tr["t"])
    ax2.plot(t, tr["v0"], color="tab:blue", label="ego (supervised)")
    k0 = ego.first
    rt = (np.arange(len(ego.speed))) * sc.dt
    ax2.plot(rt, ego.speed, color="0.4", ls="--", label="recorded driver")
    for i in np.nonzero(over)[0]:
        ax2.axvspan(t[i], t[i] + sc.dt, color="tab:red", alpha=0.15, lw=0)
    ax2.plot([], [], color="tab:red", alpha=0.3, lw=6, label="overridden steps")
    ax2.set_xlabel(f"time since the car's first recorded step {k0} (s)")
    ax2.set_ylabel("speed (m/s)")
    done = ("completed its path" if episode.completed
            else "collided" if episode.collision else "did not finish")
    lost = episode.time_lost
    ax2.set_title(f"ego {done}" + ("" if lost is None else f"; time vs recorded driver {lost:+.1f} s")
                  + f"\n{episode.overrides} of {episode.steps} steps overridden", fontsize=9)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig
