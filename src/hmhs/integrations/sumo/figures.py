"""Figures of a SUMO episode (returned as matplotlib Figures; the application layer saves them).

- :func:`snapshots`: top-down views in SUMO's coordinates (m), the road drawn from the lane and
  junction shapes of the network, each vehicle as its rectangle (front bumper position, SUMO's
  angle, length x width), at chosen times.
- :func:`timelines`: speeds, the ego's desired and applied input with overrides, each foe's
  distance to its conflict zone, and each foe's estimate over time.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["snapshots", "timelines"]

# as hmhs.plot.COLORS: the controlled vehicle blue, red only for collisions
_EGO_COLOUR = "tab:blue"
_FOE_COLOURS = ("tab:orange", "tab:green", "tab:brown", "tab:purple", "tab:pink", "tab:olive", "tab:cyan")
#: Speed-label offsets (points) per vehicle, in different directions so that labels of vehicles
#: close together inside the junction do not overlap.
_LABEL_OFFSETS = ((6, -12), (-6, -14), (6, 9), (-6, 9))


def _lane_polygon(shape: np.ndarray, width: float) -> np.ndarray:
    d = np.diff(shape, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    normals = np.vstack([n[:1], 0.5 * (n[1:] + n[:-1]), n[-1:]]) * width / 2
    return np.vstack([shape + normals, (shape - normals)[::-1]])


def _road(ax: Any, net_file: str) -> None:
    import sumolib
    from matplotlib.patches import Polygon

    net = sumolib.net.readNet(net_file, withInternal=True)
    for j in net.getNodes():
        shape = j.getShape()
        if len(shape) >= 3:
            ax.add_patch(Polygon(np.asarray(shape)[:, :2], closed=True, fc="0.75", ec="none", zorder=0))
    for e in net.getEdges(withInternal=True):
        for lane in e.getLanes():
            shp = np.asarray(lane.getShape())[:, :2]
            ax.add_patch(Polygon(_lane_polygon(shp, lane.getWidth()), closed=True, fc="0.75",
                                 ec="none", zorder=0))
            if not e.getID().startswith(":"):
                ax.plot(shp[:, 0], shp[:, 1], color="white", lw=0.6, ls=(0, (4, 4)), zorder=1)


def _vehicle(ax: Any, x: float, y: float, angle_deg: float, length: float, width: float,
             colour: str, label: str | None) -> None:
    from matplotlib.patches import Polygon

    th = np.deg2rad(90.0 - angle_deg)  # SUMO: 0 deg = north, clockwise
    d = np.array([np.cos(th), np.sin(th)])
    n = np.array([-d[1], d[0]]) * width / 2
    f = np.array([x, y])
    b = f - d * length
    ax.add_patch(Polygon([f + n, f - n, b - n, b + n], closed=True, fc=colour, ec="k", lw=0.6,
                         zorder=3, label=label))


def _separate_labels(fig: Any, ax: Any, texts: Sequence[Any]) -> None:
    """Place each speed label of a panel inside the panel where it overlaps neither an earlier
    label nor a vehicle: its own offset, else mirrored above <-> below, left <-> right, or both
    (vehicles close together in a snapshot); if no place is free, the own offset. Run after the
    layout is final (positions in display units)."""
    renderer = fig.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    placed = [p.get_window_extent(renderer) for p in ax.patches if p.get_zorder() == 3]  # vehicles
    for t in texts:
        dx, dy = t.xyann
        ha = t.get_ha()
        flip_ha = "right" if ha == "left" else "left"
        for cx, cy, h in ((dx, dy, ha), (dx, 9 if dy < 0 else -14, ha), (-dx, dy, flip_ha),
                          (-dx, 9 if dy < 0 else -14, flip_ha)):
            t.xyann = (cx, cy)
            t.set_ha(h)
            box = t.get_window_extent(renderer)
            inside = frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
            if inside and not any(box.overlaps(b) for b in placed):
                break
        else:
            t.xyann = (dx, dy)
            t.set_ha(ha)
        placed.append(t.get_window_extent(renderer))


def _view(zones: Sequence[Any], ego_path: Any, margin: float = 20.0) -> tuple[tuple[float, float], float]:
    """Centre and half-width (m) of the snapshot view: the ego's conflict zones with ``margin``
    around them, at least the 50 m of the shipped junction and its approaches (a user's network
    has its junctions anywhere; the view must follow the ego's, not the origin)."""
    ends = np.array([e for z in zones for e in z.ego], dtype=float)
    if ends.size == 0:
        return (0.0, 0.0), 50.0
    pts = ego_path.points(np.clip(ends, 0.0, ego_path.length))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    return (float(centre[0]), float(centre[1])), max(50.0, 0.5 * float((hi - lo).max()) + margin)


def snapshots(
    record: Any,
    net_file: str,
    times: Sequence[float],
    names: Sequence[str],
    zones: Sequence[Any],
    paths: Sequence[Any],
    *,
    size: tuple[float, float] = (5.0, 1.8),
    estimate_text: Sequence[str] | None = None,
    title: str = "",
) -> Any:
    """Top-down snapshots of an episode with ``record.xy`` recorded (``record_xy=True``).

    ``names[j]``: legend label of vehicle j (ego first); ``zones[i]``: conflict zone of foe i
    (not drawn: the zones are intervals of front-bumper positions); ``paths[j]``: vehicle j's
    route (drawn thin in its colour).
    """
    import matplotlib.pyplot as plt

    k_idx = [int(min(round(t / record.dt), len(record.t) - 1)) for t in times]
    cols = 2 if len(k_idx) == 4 else min(len(k_idx), 3)
    rows = int(np.ceil(len(k_idx) / cols))
    # room for a two-line title above each panel of the lower rows
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.8 * rows + 0.6), squeeze=False)
    colours = (_EGO_COLOUR, *(_FOE_COLOURS * (1 + len(names) // len(_FOE_COLOURS))))  # ego blue only
    centre, half = _view(zones, paths[0])
    cx, cy = centre
    panel_texts: list[tuple[Any, list[Any]]] = []
    for n_a, (a, k) in enumerate(zip(axes.flat, k_idx, strict=False)):
        _road(a, net_file)
        for j, path in enumerate(paths):  # each vehicle's route, thin, in its colour
            pts = path.points(np.linspace(0.0, path.length, 400))
            a.plot(pts[:, 0], pts[:, 1], color=colours[j], lw=0.7, alpha=0.6, zorder=2)
        texts = []
        at_border: dict[tuple[int, int], int] = {}
        for j in range(record.xy.shape[1]):
            x, y, ang = record.xy[k, j]
            if not np.isfinite(x):
                continue
            colour = colours[j]
            _vehicle(a, x, y, ang, size[0], size[1], colour, names[j] if k == k_idx[0] else None)
            speed = record.x[k, 2 * j + 1]
            far = max(abs(x - cx), abs(y - cy)) > half - 3.0
            where = (float(np.clip(x, cx - half + 3, cx + half - 3)),
                     float(np.clip(y, cy - half + 3, cy + half - 3)))
            if far:  # off the view: a marker at the border with its distance to the centre
                a.plot(*where, marker="o", color=colour, ms=6, zorder=4)
            off = _LABEL_OFFSETS[j % len(_LABEL_OFFSETS)]
            if far:  # label towards the centre, so that it stays inside the view; vehicles off
                # the view at the same border point get their labels one under the other
                key = (round(where[0]), round(where[1]))
                stacked = at_border.get(key, 0)
                at_border[key] = stacked + 1
                top = where[1] > cy
                off = (-8 if where[0] > cx else 8, -12 - 10 * stacked if top else 9 + 10 * stacked)
            texts.append(a.annotate(
                f"{speed:.1f} m/s" + (f", {np.hypot(x - cx, y - cy):.0f} m out" if far else ""), where,
                xytext=off, textcoords="offset points", fontsize=7, zorder=4,
                color=colour if colour != _EGO_COLOUR else "k", ha="left" if off[0] >= 0 else "right"))
        a.set_xlim(cx - half, cx + half)
        a.set_ylim(cy - half, cy + half)
        a.set_aspect("equal")
        panel_texts.append((a, texts))
        txt = f"t = {record.t[k]:.1f} s"
        if estimate_text is not None and len(estimate_text):
            # one panel's width: many foes' estimates wrap instead of running into the next panel
            txt += "\n" + "\n".join(textwrap.wrap(estimate_text[min(k, len(estimate_text) - 1)], 62))
        a.set_title(txt, fontsize=8)
        if n_a + cols >= len(k_idx):  # the lowest panel of its column: the x label (same axes)
            a.set_xlabel("x (m, SUMO)")
        a.set_ylabel("y (m, SUMO)")
        a.tick_params(labelsize=7)
    for a in list(axes.flat)[len(k_idx):]:
        a.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    for a, texts in panel_texts:
        _separate_labels(fig, a, texts)
    return fig


def timelines(
    record: Any,
    names: Sequence[str],
    zones: Sequence[Any],
    *,
    estimate_codes: np.ndarray | None = None,
    estimate_labels: Sequence[str] = (),
    violations: np.ndarray | None = None,
    title: str = "",
) -> Any:
    """Speeds, inputs with overrides, distance of each vehicle to its zone, estimates (if any)."""
    import matplotlib.pyplot as plt

    n_foe = len(names) - 1
    panels = 4 if estimate_codes is not None else 3
    fig, axes = plt.subplots(panels, 1, figsize=(11.0, 2.2 * panels + 0.6), sharex=True)
    t, tu = record.t, record.t[:-1][: len(record.u)]
    # more foes than colours on a user's network: the foe colours repeat
    colours = (_EGO_COLOUR, *(_FOE_COLOURS * (1 + len(names) // max(len(_FOE_COLOURS), 1))))
    ax = axes[0]
    for j, name in enumerate(names):
        ax.plot(t, record.x[:, 2 * j + 1], color=colours[j], label=name)
    ax.set_ylabel("speed (m/s)")
    outside = {"fontsize": 7, "loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0}
    ax.legend(**outside)
    ax = axes[1]
    ax.step(tu, record.u, where="post", color=_EGO_COLOUR, label="applied")
    ax.step(tu, record.u_desired, where="post", color="0.3", lw=0.9, ls="--",
            label="desired (nominal driver)")
    if np.any(record.overridden):
        ax.fill_between(tu, 0, 1, where=record.overridden, step="post", color=_EGO_COLOUR, alpha=0.12,
                        transform=ax.get_xaxis_transform(), label="overridden")
    ax.set_ylabel("ego input (m/s²)")
    ax.legend(**outside)
    ax = axes[2]
    for i, z in enumerate(zones):
        ax.plot(t, record.x[:, 0] - z.ego[0], color=_EGO_COLOUR, lw=0.8, alpha=min(1.0, 0.5 + 0.15 * i),
                ls=("-", "--", ":")[i % 3])
        ax.plot(t, record.x[:, 2 * (i + 1)] - z.agent[0], color=colours[i + 1], label=f"{names[i + 1]}")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylim(-60, 25)
    ax.set_ylabel("position − zone\nentry (m)")
    ax.plot([], [], color=_EGO_COLOUR, lw=0.8, label="ego (one line per zone)")
    ax.legend(**outside)
    if record.collision is not None:
        for a in axes:
            a.axvline(record.collision["time"], color="k", ls="--", lw=1)
        axes[0].annotate(f" collision (SUMO) with {record.collision['with']}",
                         (record.collision["time"], 0.05), xycoords=("data", "axes fraction"), fontsize=8)
    if estimate_codes is not None:
        ax = axes[3]
        for i in range(n_foe):
            ax.step(tu, estimate_codes[:, i] + 0.06 * i, where="post", color=colours[i + 1],
                    label=names[i + 1])
            if violations is not None and np.any(violations[:, i]):
                kv = np.flatnonzero(violations[:, i])
                ax.plot(tu[np.minimum(kv, len(tu) - 1)], estimate_codes[np.minimum(kv, len(tu) - 1), i],
                        "x", color=colours[i + 1], ms=5)
        ax.set_yticks(range(len(estimate_labels)))
        ax.set_yticklabels(estimate_labels, fontsize=7)
        ax.set_ylim(-0.5, len(estimate_labels) - 0.5)
        ax.set_ylabel("estimate")
        ax.plot([], [], "x", color="k", label="outside the model (monitor)")
        ax.legend(**outside)
    axes[-1].set_xlabel("time (s)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
