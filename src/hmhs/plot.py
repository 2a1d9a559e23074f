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
from dataclasses import dataclass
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
    ov = np.flatnonzero(result.overridden[episode])
    if "conflict1" in result.extra:
        lo1, hi1 = result.extra["conflict1"]
    else:  # a scene: from the first zone's start to the last zone's end on the ego's path
        lo1, hi1 = min(z[1][0] for z in result.zones), max(z[1][1] for z in result.zones)
    p1 = result.states[episode, :, 0]
    # in order of priority: start, first override, the controlled vehicle entering and leaving
    # the conflict intervals, estimate switches, last override
    picks: list[int] = [0]
    if ov.size:
        picks.append(int(ov[0]))
    for k in (np.flatnonzero(p1 >= lo1), np.flatnonzero(p1 > hi1)):
        if k.size:
            picks.append(int(k[0]))
    switches = result.estimate_switch_times
    rows = [s[episode, 1:] for s in switches] if isinstance(switches, tuple) else [switches[episode, 1:]]
    for t in np.sort(np.concatenate(rows)):
        if np.isfinite(t):
            picks.append(round(t / dt))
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
            u_txt = f", u = {result.u_applied[episode, k]:+.2f} m/s²"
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
        span1, span2 = extent[1] - extent[0], extent[3] - extent[2]
        # equal axes show the geometry when the two ranges are alike; a 10 m crosswalk beside a
        # 100 m road would be a thin strip, so each axis keeps its own scale then
        ax.set_aspect("equal" if max(span1, span2) <= 3.0 * min(span1, span2) else "auto")
        ax.grid(alpha=0.3)
    names = result.extra.get("agent_names", ("vehicle 1", "vehicle 2"))
    handles = [
        Patch(fc="none", ec="red", lw=2, label="Bad: both in their conflict intervals [L1,U1] x [L2,U2]"),
        Line2D([], [], color="k", lw=1.6,
               label=f"Pre_H boundary: inside, even full throttle u_H cannot clear before {names[1]}"),
        Line2D([], [], color="tab:green", lw=1.6, ls="--",
               label=f"Pre_L boundary: inside, even full braking u_L cannot let {names[1]} pass first"),
        Patch(fc="#9ecae1", alpha=0.6, label="capture set Ĉ_q̂ = Pre_L ∩ Pre_H: no input avoids Bad"),
        Line2D([], [], color="0.3", lw=1.4, ls=":",
               label=f"capture set without the estimator, Ĉ_{result.estimate_names[0]}"),
        Line2D([], [], color="0.5", lw=0.8, label="(p1, p2) so far"),
        Line2D([], [], marker="o", ls="", mfc="gold", mec="k", label="(p1, p2) now, outside Ĉ_q̂ (safe)"),
        Line2D([], [], marker="o", ls="", mfc="red", mec="k", label="(p1, p2) now, in Ĉ_q̂"),
    ]
    fig.text(0.5, 0.995, "Slices at the current speeds (v1, v2) and estimate q̂; axes: positions "
             "along each path (m)", ha="center", va="top", fontsize=10)
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.13 if nrow > 1 else 0.26, 1, 0.975))
    return fig


#: The controlled vehicle is blue, the agents follow; red is kept for collisions and conflict zones
#: (here and in the SUMO and Gymnasium figures).
COLORS: tuple[str, ...] = ("tab:blue", "tab:orange", "tab:green", "tab:brown", "tab:pink", "tab:gray",
                           "tab:olive", "tab:cyan")


@dataclass(frozen=True)
class AgentTrack:
    """One human-driven agent of a recorded episode, as the figures need it.

    ``zone`` is the agent's conflict interval on its own path, ``ego_zone`` the controlled
    vehicle's interval for the same conflict; ``estimate`` indexes ``estimate_names`` per
    sample, ``mode`` indexes ``mode_names`` per step.
    """

    name: str
    position: np.ndarray
    speed: np.ndarray
    zone: tuple[float, float]
    ego_zone: tuple[float, float]
    estimate: np.ndarray
    estimate_names: tuple[str, ...]
    mode: np.ndarray
    mode_names: tuple[str, ...]


@dataclass(frozen=True)
class EpisodeView:
    """A recorded episode in the form every figure reads (built by :func:`episode_view`)."""

    time: np.ndarray
    ego_name: str
    ego_position: np.ndarray
    ego_speed: np.ndarray
    agents: tuple[AgentTrack, ...]
    u_desired: np.ndarray
    u_applied: np.ndarray
    overridden: np.ndarray
    u_bounds: tuple[float, float] | None
    collision: bool
    collision_time: float
    min_separation: float
    overrides: int
    supervised: bool


def episode_view(result: Any, episode: int = 0) -> EpisodeView:
    """The figures' view of one recorded episode: a two-vehicle ``SimulationResult`` or an
    N-agent ``SceneResult`` (``hmhs.simulate.simulate_scene``; an agent with several zones is
    shown once per zone)."""
    _require_recorded(result)
    xs = result.states[episode]
    if hasattr(result, "zones") and hasattr(result, "agent_names"):  # SceneResult
        tracks = []
        for i, ego_zone, zone in result.zones:
            tracks.append(AgentTrack(
                name=result.agent_names[i], position=xs[:, 2 + 2 * i], speed=xs[:, 3 + 2 * i],
                zone=tuple(zone), ego_zone=tuple(ego_zone), estimate=result.estimates[episode, :, i],
                estimate_names=tuple(result.estimate_names[i]), mode=result.modes[episode, :, i],
                mode_names=tuple(result.mode_names[i]),
            ))
        return EpisodeView(
            time=result.time, ego_name=result.extra.get("ego_name", "ego"), ego_position=xs[:, 0],
            ego_speed=xs[:, 1], agents=tuple(tracks), u_desired=result.u_desired[episode],
            u_applied=result.u_applied[episode], overridden=result.overridden[episode],
            u_bounds=result.extra.get("u_bounds"), collision=bool(result.collision[episode]),
            collision_time=float(result.collision_time[episode]),
            min_separation=float(result.min_separation[episode]),
            overrides=int(result.overrides[episode]), supervised=bool(result.supervised),
        )
    names = result.extra.get("agent_names", ("vehicle 1", "vehicle 2"))
    agent = AgentTrack(
        name=names[1], position=xs[:, 2], speed=xs[:, 3], zone=tuple(result.extra["conflict2"]),
        ego_zone=tuple(result.extra["conflict1"]), estimate=result.estimates[episode],
        estimate_names=tuple(result.estimate_names), mode=result.modes[episode],
        mode_names=tuple(result.mode_names),
    )
    return EpisodeView(
        time=result.time, ego_name=names[0], ego_position=xs[:, 0], ego_speed=xs[:, 1],
        agents=(agent,), u_desired=result.u_desired[episode], u_applied=result.u_applied[episode],
        overridden=result.overridden[episode], u_bounds=result.extra.get("u_bounds"),
        collision=bool(result.collision[episode]), collision_time=float(result.collision_time[episode]),
        min_separation=float(result.min_separation[episode]), overrides=int(result.overrides[episode]),
        supervised=bool(result.supervised),
    )


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs ``[a, b)`` of True in a boolean array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _segments(values: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs ``(start, stop, value)`` of equal consecutive integers."""
    if values.size == 0:
        return []
    cut = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [values.size]])
    return [(int(a), int(b), int(values[a])) for a, b in zip(starts, stops, strict=True)]


def _events_end(view: EpisodeView) -> float:
    """Last sample time at which anything happens: a vehicle inside a conflict interval, an
    override, a collision, an estimate or mode change."""
    t = view.time
    last = 0
    busy = view.overridden.astype(bool).copy()
    for a in view.agents:
        busy_s = ((view.ego_position >= a.ego_zone[0]) & (view.ego_position <= a.ego_zone[1])) | \
                 ((a.position >= a.zone[0]) & (a.position <= a.zone[1]))
        idx = np.flatnonzero(busy_s)
        if idx.size:
            last = max(last, int(idx[-1]))
        for seq in (a.estimate, a.mode):
            ch = np.flatnonzero(np.diff(np.asarray(seq)) != 0)
            if ch.size:
                last = max(last, int(ch[-1]) + 1)
    idx = np.flatnonzero(busy)
    if idx.size:
        last = max(last, int(idx[-1]) + 1)
    end = float(t[min(last, t.size - 1)])
    if view.collision:
        end = max(end, view.collision_time)
    return end


def plot_timeline(result: Any, *, episode: int = 0, title: str | None = None,
                  until: float | str | None = "auto") -> Any:
    """Positions, conflict windows, speeds, input and, per agent, estimate and true mode.

    Works for any number of agents (``result`` a recorded ``SimulationResult`` or an
    :class:`EpisodeView`). Panels: (1) positions along each path with each agent's conflict
    interval as a band of its colour and the in-zone parts drawn thick; (2) conflict windows:
    per agent, the times the controlled vehicle is in that conflict's interval and the times
    the agent is in its own (a collision is both at once); (3) speeds; (4) desired and applied
    input (m/s²), overrides shaded; (5) per agent, the estimate q̂ (upper bar) and the true
    hidden mode (lower bar). ``title`` names the run. ``until``: the last time shown (s);
    ``"auto"`` ends the axis a margin after the last event (a vehicle in a conflict interval, an
    override, a collision, a switch) when that comes well before the end of the run, and the
    title says how much is shown; None shows the whole run. Returns the
    ``matplotlib.figure.Figure``.
    """
    view = result if isinstance(result, EpisodeView) else episode_view(result, episode)
    t_end = float(view.time[-1])
    shown = t_end
    if until == "auto":
        ev = _events_end(view)
        shown = min(t_end, ev + max(3.0, 0.25 * ev))
        if shown > 0.8 * t_end:
            shown = t_end
    elif until is not None:
        shown = min(t_end, float(until))
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    t = view.time
    ts = t[:-1]
    n = len(view.agents)
    fig, axes = plt.subplots(
        5, 1, figsize=(9.5, 11.5 + 0.5 * n), sharex=True,
        gridspec_kw={"height_ratios": [3, 0.6 + 0.5 * n, 2, 2, 0.6 + 0.7 * n]},
    )
    # (1) positions
    ax = axes[0]
    ego_label = view.ego_name if "automated" in view.ego_name or "controlled" in view.ego_name \
        else view.ego_name + " (controlled)"
    tracks = [(ego_label, view.ego_position, None, COLORS[0])]
    tracks += [(a.name, a.position, a.zone, COLORS[(i + 1) % len(COLORS)])
               for i, a in enumerate(view.agents)]
    for name, pos, _zone, color in tracks:
        ax.plot(t, pos, color=color, label=name)
    for a, (_, pos, zone, color) in zip(view.agents, tracks[1:], strict=True):
        ax.axhspan(*zone, color=color, alpha=0.12, lw=0)
        ax.plot(t, np.where((pos >= zone[0]) & (pos <= zone[1]), pos, np.nan), color=color, lw=5,
                alpha=0.5)
        ego_in = (view.ego_position >= a.ego_zone[0]) & (view.ego_position <= a.ego_zone[1])
        ax.plot(t, np.where(ego_in, view.ego_position, np.nan), color=COLORS[0], lw=5, alpha=0.5)
    # the collision is found exactly between samples: mark the whole step it happens in, which
    # can start before the sample where both vehicles are first seen inside their intervals
    step = float(t[1] - t[0]) if len(t) > 1 else 0.0
    if view.collision:
        ax.axvspan(view.collision_time, view.collision_time + step, color="red", alpha=0.35, lw=0)
    ax.set_ylabel("position along\nits path (m)")
    extra = [Line2D([], [], color="0.4", lw=5, alpha=0.5, label="inside its conflict interval"),
             Patch(fc="0.5", alpha=0.15, label="agent's conflict interval (band, agent's colour)")]
    if view.collision:
        extra.append(Patch(fc="red", alpha=0.35, label="collision (in this step, between samples)"))
    ax.legend(handles=[*ax.get_legend_handles_labels()[0], *extra], loc="upper left", fontsize=8)
    head = title or ("supervised" if view.supervised else "no supervisor")
    sep = f"min separation {view.min_separation:.2f} m" + (" (< 0: both in the conflict)"
                                                           if view.min_separation < 0 else "")
    part = (f"\nfirst {shown:.0f} s of {t_end:.0f} s shown: no vehicle in a conflict interval, "
            "no override and no switch after that" if shown < t_end else "")
    ax.set_title(f"{head}: {'COLLISION' if view.collision else 'no collision'}, "
                 f"{view.overrides} overrides, {sep}{part}", fontsize=10)
    if shown < t_end:
        vis = view.time <= shown
        ys = [view.ego_position[vis]] + [a.position[vis] for a in view.agents]
        lo_y, hi_y = min(float(np.min(y)) for y in ys), max(float(np.max(y)) for y in ys)
        pad = 0.05 * (hi_y - lo_y or 1.0)
        ax.set_ylim(lo_y - pad, hi_y + pad)

    # (2) conflict windows
    ax = axes[1]
    for i, a in enumerate(view.agents):
        y = n - 1 - i
        ego_in = (view.ego_position >= a.ego_zone[0]) & (view.ego_position <= a.ego_zone[1])
        ag_in = (a.position >= a.zone[0]) & (a.position <= a.zone[1])
        for lo, hi in _runs(ego_in[:-1]):
            ax.barh(y + 0.17, t[hi] - t[lo], left=t[lo], height=0.3, color=COLORS[0])
        for lo, hi in _runs(ag_in[:-1]):
            ax.barh(y - 0.17, t[hi] - t[lo], left=t[lo], height=0.3, color=COLORS[(i + 1) % len(COLORS)])
        for lo, hi in _runs(ego_in[:-1] & ag_in[:-1]):
            ax.barh(y, t[hi] - t[lo], left=t[lo], height=0.75, color="none", ec="red", lw=1.5)
    if view.collision:
        ax.axvspan(view.collision_time, view.collision_time + step, color="red", alpha=0.35, lw=0)
    ax.set_yticks(range(n))
    ax.set_yticklabels([a.name for a in reversed(view.agents)], fontsize=8)
    ax.set_ylim(-0.6, n - 0.4)
    ax.set_ylabel("conflict\nwindows")
    ax.legend(handles=[Patch(fc=COLORS[0], label=f"{view.ego_name} in this conflict's interval"),
                       Patch(fc="0.6", label="agent in its interval (agent's colour)"),
                       Patch(fc="none", ec="red", label="both: collision")],
              loc="upper right", fontsize=7, ncol=3)

    # (3) speeds
    ax = axes[2]
    ax.plot(t, view.ego_speed, color=COLORS[0], label=view.ego_name)
    for i, a in enumerate(view.agents):
        ax.plot(t, a.speed, color=COLORS[(i + 1) % len(COLORS)], label=a.name)
    ax.set_ylabel("speed (m/s)")
    ax.legend(loc="best", fontsize=8, framealpha=0.9)  # "best": never over the curves it names

    # (4) input
    ax = axes[3]
    for j, (a0, b0) in enumerate(_runs(view.overridden)):
        ax.axvspan(t[a0], t[b0], color="red", alpha=0.15, lw=0, label="override" if j == 0 else None)
    ax.step(ts, view.u_desired, where="post", color="0.3", ls="--", label="desired u (driver)")
    ax.step(ts, view.u_applied, where="post", color=COLORS[0], label="applied u")
    if view.u_bounds is not None:
        lo, hi = view.u_bounds
        ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
    ax.set_ylabel("input u (m/s²)")
    ax.legend(loc="lower right", fontsize=8)

    # (5) estimates and true modes, one lane per agent; the sequence written out above each lane
    ax = axes[4]
    span = float(t[-1] - t[0]) or 1.0
    for i, a in enumerate(view.agents):
        y = n - 1 - i
        color = COLORS[(i + 1) % len(COLORS)]
        seq = []
        for lo, hi, e in _segments(a.estimate):
            right = t[min(hi, t.size - 1)]
            ax.barh(y + 0.18, right - t[lo], left=t[lo], height=0.32, color="tab:purple",
                    alpha=0.25 + 0.5 * (e / max(1, len(a.estimate_names) - 1)), ec="white")
            if right - t[lo] > 0.06 * span:
                ax.text(t[lo] + 0.005 * span, y + 0.18, a.estimate_names[e], va="center", fontsize=7)
            seq.append(a.estimate_names[e] + (f" at {t[lo]:.1f} s" if lo else ""))
        modes = []
        for lo, hi, m in _segments(a.mode):
            right = t[min(hi, ts.size)]
            ax.barh(y - 0.18, right - t[lo], left=t[lo], height=0.32, color=color, alpha=0.6, ec="white")
            if right - t[lo] > 0.03 * span:
                ax.text(t[lo] + 0.005 * span, y - 0.18, a.mode_names[m], va="center", fontsize=7)
            modes.append(a.mode_names[m] + (f" at {t[lo]:.1f} s" if lo else ""))
        ax.text(t[0], y + 0.38, "q̂: " + " → ".join(seq) + ";   mode: " + " → ".join(modes),
                va="bottom", fontsize=7)
    ax.set_yticks(range(n))
    ax.set_yticklabels([a.name for a in reversed(view.agents)], fontsize=8)
    ax.set_ylim(-0.5, n - 0.05 + 0.35)
    ax.set_ylabel("estimate q̂ /\ntrue mode")
    ax.set_xlabel("time (s)")
    ax.legend(handles=[Patch(fc="tab:purple", alpha=0.5, label="estimate q̂ (upper bar, set of modes)"),
                       Patch(fc="0.6", label="true hidden mode (lower bar, agent's colour)")],
              loc="upper right", fontsize=7, ncol=2, framealpha=0.9)
    for a in axes:
        a.grid(alpha=0.3)
    axes[0].set_xlim(float(view.time[0]), shown)
    if shown < t_end:  # the speed panel's range over what is shown
        vis = view.time <= shown
        vs = [view.ego_speed[vis]] + [a.speed[vis] for a in view.agents]
        lo_v, hi_v = min(float(np.min(v)) for v in vs), max(float(np.max(v)) for v in vs)
        pad = 0.08 * (hi_v - lo_v or 1.0)
        axes[2].set_ylim(lo_v - pad, hi_v + pad)
    fig.tight_layout()
    return fig


# --- top-down view ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Lane:
    """An agent's path in the plane, parametrised by arc length (its position coordinate, m).

    ``points`` is a polyline (K, 2); ``s0`` the path coordinate at ``points[0]``. Vehicles are
    drawn as ``length`` x ``width`` rectangles whose front is at the path coordinate.
    """

    name: str
    points: np.ndarray
    s0: float = 0.0
    length: float = 4.5
    width: float = 1.8

    @staticmethod
    def straight(name: str, start: Sequence[float], heading_deg: float, s0: float, extent: float,
                 **size: float) -> Lane:
        """A straight path of ``extent`` m from ``start`` (at coordinate ``s0``) along
        ``heading_deg``; ``size``: vehicle ``length``, ``width``."""
        h = np.deg2rad(heading_deg)
        a = np.asarray(start, dtype=float)
        return Lane(name, np.array([a, a + extent * np.array([np.cos(h), np.sin(h)])]), s0, **size)

    @staticmethod
    def turn(name: str, start: Sequence[float], heading_deg: float, s0: float, before: float,
             radius: float, angle_deg: float, after: float, **size: float) -> Lane:
        """Straight ``before`` m, a circular arc (``angle_deg`` > 0: left), straight ``after`` m."""
        h = np.deg2rad(heading_deg)
        a = np.asarray(start, dtype=float)
        d = np.array([np.cos(h), np.sin(h)])
        p1 = a + before * d
        sign = 1.0 if angle_deg > 0 else -1.0
        centre = p1 + sign * radius * np.array([-d[1], d[0]])
        phi = np.linspace(0.0, np.deg2rad(abs(angle_deg)), 40)
        start_ang = np.arctan2(p1[1] - centre[1], p1[0] - centre[0])
        arc = centre + radius * np.column_stack([np.cos(start_ang + sign * phi),
                                                 np.sin(start_ang + sign * phi)])
        h2 = h + np.deg2rad(angle_deg)
        end = arc[-1] + after * np.array([np.cos(h2), np.sin(h2)])
        return Lane(name, np.vstack([a, arc, end]), s0, **size)

    def _arclength(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return self.s0 + np.concatenate([[0.0], np.cumsum(seg)])

    def pose(self, s: Any) -> tuple[np.ndarray, np.ndarray]:
        """Point(s) ``(..., 2)`` and heading(s) (rad) at path coordinate(s) ``s`` (extrapolated
        along the end segments)."""
        s = np.asarray(s, dtype=float)
        cum = self._arclength()
        j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        a, b = self.points[j], self.points[j + 1]
        seg = np.maximum(cum[j + 1] - cum[j], 1e-12)
        f = ((s - cum[j]) / seg)[..., None]
        xy = a + f * (b - a)
        return xy, np.arctan2(b[..., 1] - a[..., 1], b[..., 0] - a[..., 0])

    def stretch(self, lo: float, hi: float, n: int = 60) -> np.ndarray:
        """Polyline of the path between coordinates ``lo`` and ``hi``."""
        return self.pose(np.linspace(lo, hi, n))[0]


@dataclass(frozen=True)
class RoadMap:
    """Lanes of a scene (controlled vehicle first, then one per agent, same order as the scene),
    the lane width and the window drawn (x_min, x_max, y_min, y_max)."""

    lanes: tuple[Lane, ...]
    lane_width: float
    window: tuple[float, float, float, float]


def _strip(xy: np.ndarray, width: float) -> np.ndarray:
    """Polygon of a polyline thickened to ``width``."""
    d = np.gradient(xy, axis=0)
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    return np.vstack([xy + 0.5 * width * nrm, (xy - 0.5 * width * nrm)[::-1]])


def plot_topdown(result: Any, roadmap: RoadMap, *, instants: Sequence[int] | None = None,
                 episode: int = 0, title: str | None = None) -> Any:
    """Top-down view of the roads with the vehicles drawn as rectangles at several instants.

    Each panel shows the lanes (grey), the conflict zones on the controlled vehicle's path
    (red: the part of its path where it can collide with an agent), and every vehicle as a
    rectangle of its size at its position (front at the path coordinate). Vehicles outside the
    window are marked near the border they are beyond by an arrow along their heading and their
    distance to the border. ``instants``
    defaults to :func:`default_instants` (the snapshot times). Returns the Figure.
    """
    view = result if isinstance(result, EpisodeView) else episode_view(result, episode)
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon

    if len(roadmap.lanes) != len(view.agents) + 1:
        raise field_error(ConfigError, "roadmap.lanes", f"must hold {len(view.agents) + 1} lanes "
                          "(controlled vehicle first, then one per agent)", len(roadmap.lanes))
    ks = list(default_instants(result, episode) if instants is None else instants)
    steps = view.time.size - 1
    x0, x1, y0, y1 = roadmap.window
    ncol = min(3, len(ks))
    nrow = int(np.ceil(len(ks) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 4.7 * nrow + 1.0), squeeze=False)
    for ax in axes.flat[len(ks):]:
        ax.set_visible(False)
    positions = [view.ego_position] + [a.position for a in view.agents]
    colors = [COLORS[i % len(COLORS)] for i in range(len(positions))]
    names = [view.ego_name] + [a.name for a in view.agents]
    for ax, k in zip(axes.flat, ks, strict=False):
        k = min(max(int(k), 0), steps)
        for lane in roadmap.lanes:
            xy = lane.points
            dense = lane.stretch(lane.s0, lane._arclength()[-1], 200) if len(xy) > 2 else xy
            ax.add_patch(Polygon(_strip(dense, roadmap.lane_width), closed=True, fc="0.88", ec="0.75",
                                 lw=0.5, zorder=0))
            ax.plot(dense[:, 0], dense[:, 1], color="0.6", lw=0.6, ls=(0, (4, 4)), zorder=1)
        ego = roadmap.lanes[0]
        for a in view.agents:  # conflict zone of each agent on the controlled vehicle's path
            seg = ego.stretch(*a.ego_zone)
            ax.add_patch(Polygon(_strip(seg, roadmap.lane_width), closed=True, fc="red", alpha=0.18,
                                 ec="red", lw=0.8, zorder=1))
        for j, (lane, pos, color) in enumerate(zip(roadmap.lanes, positions, colors, strict=True)):
            s = float(pos[k])
            (cx, cy), h = lane.pose(s - 0.5 * lane.length)
            inside = x0 <= cx <= x1 and y0 <= cy <= y1
            if inside:
                c, sn = np.cos(h), np.sin(h)
                half = 0.5 * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [lane.length, lane.width]
                corners = np.column_stack([cx + c * half[:, 0] - sn * half[:, 1],
                                           cy + sn * half[:, 0] + c * half[:, 1]])
                ax.add_patch(Polygon(corners, closed=True, fc=color, ec="k", lw=0.8, zorder=3))
            else:  # off the view: its heading (an arrow near the border it is beyond) and distance
                bx, by = float(np.clip(cx, x0, x1)), float(np.clip(cy, y0, y1))
                dist = float(np.hypot(cx - bx, cy - by))
                ux, uy = (cx - bx) / max(dist, 1e-9), (cy - by) / max(dist, 1e-9)
                px, py = bx - 0.1 * (x1 - x0) * ux, by - 0.1 * (y1 - y0) * uy
                hx, hy = 0.07 * (x1 - x0) * np.cos(h), 0.07 * (y1 - y0) * np.sin(h)
                tail = (px - 0.5 * hx, py - 0.5 * hy)
                ax.annotate("", xy=(px + 0.5 * hx, py + 0.5 * hy), xytext=tail,
                            arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.5}, zorder=3)
                # labels of vehicles leaving through the same border point are stacked
                shift = 0.045 * (y1 - y0) * (j % 3 - 1) if abs(ux) >= abs(uy) else 0.0
                ax.text(bx - 0.2 * (x1 - x0) * ux + (0.06 * (x1 - x0) if abs(ux) < abs(uy) else 0.0),
                        by - 0.2 * (y1 - y0) * uy + shift, f"{dist:.0f} m\naway", color=color,
                        fontsize=7, ha="center", va="center", zorder=3)
        u_txt = ""
        if k < steps:
            u_txt = f", u = {view.u_applied[k]:+.2f} m/s²" + (" (override)" if view.overridden[k] else "")
        ax.set_title(f"t = {view.time[k]:.1f} s{u_txt}", fontsize=9)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    handles = [Patch(fc=c, ec="k", label=n + (" (controlled)" if i == 0 and "automated" not in n
                                               and "controlled" not in n else ""))
               for i, (c, n) in enumerate(zip(colors, names, strict=True))]
    handles += [Patch(fc="0.88", ec="0.75", label="lane"),
                Patch(fc="red", alpha=0.18, ec="red", label="conflict zone on the controlled vehicle's path"),
                Line2D([], [], color="0.4", marker=r"$\rightarrow$", ls="", ms=10,
                       label="vehicle beyond this border: its heading, its distance")]
    fig.legend(handles=handles, loc="lower center", ncol=3 if ncol >= 2 else 1, fontsize=8,
               frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    bottom = (0.07 if nrow > 1 else 0.13) if ncol >= 2 else 0.04 * len(handles)
    fig.tight_layout(rect=(0, bottom, 1, 0.97 if title else 1), h_pad=2.0)
    return fig
