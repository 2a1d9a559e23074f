"""A scene file (TOML, ``hmhs.config`` scene format) from a recorded scenario: the real map's
paths and derived zones with simulated drivers, for every command that takes ``--config``.

The ego is one recorded car (its recorded path; path coordinate = arc length of its centre),
the agents are the recorded cars that have a conflict zone with it (their recorded paths, the
zones of :func:`hmhs.integrations.commonroad.model.derive_zones` rounded outwards to 0.1 m),
every driver gets the paper's modes a -> c -> b (β = 0.6, 0, −0.6, d̄ = 0.4) and its
thresholds. The run starts from the recorded state at the ego's first step (an agent not yet
recorded then starts at the beginning of its path); the campaign draws positions within 10 m
and speeds within 3 m/s of it. Human drivers keep rolling (``vmin = 1`` m/s), the ego can stop.

Examples
--------
>>> from hmhs.integrations.commonroad.scenefile import outward
>>> outward(3.14159, 9.00001)
(3.1, 9.1)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hmhs.integrations.commonroad.model import EGO_U, PAPER_BANDS

__all__ = ["outward", "scene_toml"]


def outward(lo: float, hi: float) -> tuple[float, float]:
    """``[lo, hi]`` rounded outwards to 0.1 m."""
    return math.floor(lo * 10 + 1e-9) / 10, math.ceil(hi * 10 - 1e-9) / 10


def _f(x: float) -> str:
    return repr(round(float(x), 3))


def scene_toml(rec: Any, ego_id: int) -> str:
    """The scene file text for ego ``ego_id`` of ``rec`` (module docstring)."""
    sc = rec.scenario
    ego = rec.tracks[ego_id]
    partners = sorted(a for (e, a) in rec.zones if e == ego_id)
    vmax_e = math.ceil(float(np.max(ego.speed)) + 1.0)
    vmax_a = float(rec.vmax)
    k0 = ego.first
    b = PAPER_BANDS
    lines = [
        "# hmhs scene file imported from a CommonRoad scenario: the real map's paths and conflict",
        "# zones (derived from the vehicles' rectangles along the recorded paths), simulated drivers.",
        f"# scenario {sc.name}, ego = recorded car {ego_id}; agents = the recorded cars with a zone with it.",
        "",
        f'name = "{sc.name}-{ego_id}"',
        f'description = "{sc.name}: recorded car {ego_id} as the ego, '
        f'{len(partners)} agents with conflict zones"',
        "",
        "[scene]",
        f"dt = {_f(sc.dt)}",
        f"window = {_f(b.window)}",
        "",
        "[ego]",
        f'name = "ego (recorded car {ego_id})"',
        "vmin = 0.0",
        f"vmax = {_f(vmax_e)}",
        f"u_low = {_f(EGO_U[0])}",
        f"u_high = {_f(EGO_U[1])}",
    ]
    x0 = [0.0, min(float(ego.speed[0]), vmax_e)]
    boxes_p = [(0.0, 10.0)]
    boxes_v = [(max(0.0, x0[1] - 3.0), min(vmax_e, x0[1] + 3.0))]
    for a in partners:
        t = rec.tracks[a]
        zs = rec.zones[(ego_id, a)]
        zones = ", ".join(
            "{{ ego = [{}, {}], agent = [{}, {}] }}".format(*map(_f, outward(*z.ego)),
                                                        *map(_f, outward(*z.agent)))
            for z in zs)
        lines += [
            "",
            "[[agents]]",
            f'name = "car {a}"',
            "vmin = 1.0",
            f"vmax = {_f(vmax_a)}",
            f"d_bar = {_f(b.d_bar)}",
            "modes = {{ a = {}, c = {}, b = {} }}".format(*tuple(map(_f, b.beta))),
            "thresholds = {{ y_cb = {}, y_b = {} }}".format(*tuple(map(_f, b.thresholds))),
            f"zones = [{zones}]",
        ]
        j = k0 - t.first
        if 0 <= j <= t.last - t.first:
            p, v = float(rec.paths[a].coords[j]), float(t.speed[j])
        else:
            p, v = 0.0, float(t.speed[0])
        v = min(max(v, 1.0), vmax_a)
        x0 += [p, v]
        boxes_p.append((max(0.0, p - 10.0), p + 10.0))
        boxes_v.append((max(1.0, v - 3.0), min(vmax_a, v + 3.0)))
    n = len(partners)
    lines += [
        "",
        "[run]",
        "initial_state = [" + ", ".join(_f(v) for v in x0) + "]",
        "switch_times = [" + ", ".join("[4.0, 9.0]" for _ in range(n)) + "]",
        "desired_input = 1.0",
        'disturbance = "uniform"',
        "duration = 30.0",
        "seed = 0",
        "",
        "[campaign]",
        "episodes = 1000",
        "seed = 0",
        "chunk_size = 500",
        "duration = 30.0",
        'supervisors = "all"',
        "positions = [" + ", ".join(f"[{_f(lo)}, {_f(hi)}]" for lo, hi in boxes_p) + "]",
        "speeds = [" + ", ".join(f"[{_f(lo)}, {_f(hi)}]" for lo, hi in boxes_v) + "]",
    ]
    return "\n".join(lines) + "\n"
