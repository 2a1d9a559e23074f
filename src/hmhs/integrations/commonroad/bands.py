"""Hidden-mode bands fitted from recorded drivers, their coverage, the monitor and Def. 10 on data.

Samples
    Every recorded vehicle's accelerations ``a_k = (v_{k+1} − v_k) / dt`` (finite differences of
    the recorded speeds, every step of every vehicle).
Fit (:func:`fit_bands`)
    The chain a -> c -> b keeps its structure: ``β_c = 0``; with ``lo``, ``hi`` the
    ``(1 − coverage)/2`` and ``(1 + coverage)/2`` quantiles of the samples, the three bands tile
    ``[lo, hi]`` without a gap: ``d̄ = max(hi, −lo) / 2.8``, ``β_a = hi − d̄``,
    ``β_b = lo + d̄`` (so ``d̄ < |β| < 2 d̄`` as the paper's Sec. VIII requires of its modes,
    whenever ``hi`` and ``−lo`` are within a factor 1.8 of each other). The thresholds follow
    from Def. 10 (i) as the scene checks them: ``θ_cb = min(0, β_a − d̄)``, ``θ_b = −d̄``. The
    window is fitted afterwards (:func:`fit_window`).
Labels (the mode a driver showed)
    The stated rule: at step k the mode whose β is nearest to ``a_k``.
Coverage (:func:`coverage`)
    Per mode, the share of the samples labelled with it that lie outside its band, and the share
    of all samples outside every band.
Monitor and Def. 10 (:func:`check_drivers`)
    Each recorded vehicle's speeds go through :class:`hmhs.monitor.ModelMonitor` (exact readings)
    and through the scene's moving-average rule and estimator (:class:`hmhs.estimator.OnlineEstimate`);
    Def. 10 (i) on data: at every step after the first full window, is the labelled mode inside
    the estimate? Counted over all steps, and over the steps whose labels so far follow the chain
    (never back from b to c or a, or from c to a: the part of a record where the model's mode
    dynamics hold).

Examples
--------
>>> import numpy as np
>>> from hmhs.integrations.commonroad.bands import fit_bands
>>> b = fit_bands(np.linspace(-2.0, 2.0, 1001), coverage=1.0)
>>> [round(x, 3) for x in (*b.beta, b.d_bar)], b.thresholds
([1.286, 0.0, -1.286, 0.714], (0.0, -0.7142857142857143))
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmhs.errors import ConfigError, field_error
from hmhs.integrations.commonroad.model import PAPER_BANDS, Bands

__all__ = ["WINDOWS", "accelerations", "check_drivers", "coverage", "fit_bands", "fit_window", "labels"]

#: Candidate detection windows (s) of :func:`fit_window`, multiples of the recordings' 0.2 s.
WINDOWS: tuple[float, ...] = (0.4, 0.6, 0.8, 1.0, 1.4, 2.0)


def accelerations(scenario: Any) -> np.ndarray:
    """Every finite-difference acceleration of every recorded vehicle (m/s²)."""
    parts = [np.diff(t.speed) / scenario.dt for t in scenario.vehicles if len(t.speed) > 1]
    return np.concatenate(parts) if parts else np.zeros(0)


def fit_bands(samples: np.ndarray, coverage: float = 0.99, name: str = "fitted") -> Bands:
    """Bands of the chain a -> c -> b tiling the central ``coverage`` of ``samples`` (module
    docstring)."""
    x = np.asarray(samples, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 10:
        raise field_error(ConfigError, "samples", "need at least 10 finite accelerations", x.size)
    if not (0.5 <= coverage <= 1.0):
        raise field_error(ConfigError, "coverage", "must be in [0.5, 1]", coverage)
    lo, hi = np.quantile(x, [(1 - coverage) / 2, (1 + coverage) / 2])
    lo, hi = min(float(lo), -1e-3), max(float(hi), 1e-3)
    d = max(hi, -lo) / 2.8
    beta = (hi - d, 0.0, lo + d)
    env = (min(PAPER_BANDS.envelope[0], float(x.min()) - 1.0),
           max(PAPER_BANDS.envelope[1], float(x.max()) + 1.0))
    return Bands(beta, d, PAPER_BANDS.window, (min(0.0, beta[0] - d), -d), env, name)


def labels(acc: np.ndarray, bands: Bands) -> np.ndarray:
    """The mode (0 = a, 1 = c, 2 = b) whose β is nearest to each acceleration."""
    beta = np.asarray(bands.beta)
    return np.argmin(np.abs(np.asarray(acc)[..., None] - beta), axis=-1)


def coverage(samples: np.ndarray, bands: Bands) -> dict[str, Any]:
    """Shares of the samples each band leaves out (module docstring)."""
    x = np.asarray(samples, dtype=float)
    lab = labels(x, bands)
    out: dict[str, Any] = {"samples": int(x.size), "per_mode": {}}
    inside_any = np.zeros(x.shape, dtype=bool)
    for i, (q, (lo, hi)) in enumerate(bands.bands().items()):
        inside = (x >= lo) & (x <= hi)
        inside_any |= inside
        mine = lab == i
        out["per_mode"][q] = {"band": [lo, hi], "labelled": int(mine.sum()),
                              "outside_own_band": float(np.mean(~inside[mine])) if mine.any() else 0.0}
    out["outside_every_band"] = float(np.mean(~inside_any)) if x.size else 0.0
    return out


def check_drivers(scenario: Any, bands: Bands) -> dict[str, Any]:
    """The model monitor's flags and the Def. 10 (i) check on every recorded vehicle (module
    docstring)."""
    from hmhs.estimator import OnlineEstimate
    from hmhs.integrations.commonroad.model import Zone as _Z
    from hmhs.integrations.commonroad.model import scene_for
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.monitor import ModelMonitor

    dt = scenario.dt
    vmax = float(np.ceil(max(float(t.speed.max()) for t in scenario.vehicles) + 1.0))
    scene = scene_for(["driver"], [(_Z((0.0, 1.0), (0.0, 1.0), "crossing"),)], bands, vmax, vmax, dt)
    est = scene.estimators[0]
    w = int(round(bands.window / dt))
    flagged = steps = flag_steps = 0
    excluded = checked = chain_steps = chain_excluded = size = 0
    for t in scenario.vehicles:
        v = np.minimum(t.speed, vmax)
        if len(v) < 2:
            continue
        mon = ModelMonitor(LongitudinalDynamics(0.0, vmax), list(bands.bands().values()), dt, window=w)
        mon.reset(1)
        online = OnlineEstimate(est, scene.detection_rule(0), batch=1)
        lab = labels(np.diff(v) / dt, bands)
        worst, broken = 0, False
        for k in range(len(v)):
            mon.update([v[k]], time=k * dt)
            idx = online.update(np.array([v[k]]))
            if k == 0 or k < w:
                continue
            q = "acb"[lab[k - 1]]  # the mode shown over the step ending at k
            estimate = est.modes[int(idx[0])]
            broken |= int(lab[k - 1]) < worst  # went back along the chain (b -> c, c -> a, ...)
            worst = max(worst, int(lab[k - 1]))
            in_chain = not broken
            checked += 1
            size += len(estimate)
            bad = q not in estimate
            excluded += bad
            if in_chain:
                chain_steps += 1
                chain_excluded += bad
        flagged += bool(mon.violated[0])
        flag_steps += int(mon.count[0])
        steps += len(v)
    return {
        "bands": bands.name, "vehicles": len(scenario.vehicles), "flagged_vehicles": flagged,
        "flag_rate_vehicles": flagged / max(len(scenario.vehicles), 1),
        "violation_steps": flag_steps, "steps": steps, "violation_step_rate": flag_steps / max(steps, 1),
        "def10_checked_steps": checked, "def10_excluded_steps": excluded,
        "def10_excluded_rate": excluded / max(checked, 1),
        "def10_chain_steps": chain_steps, "def10_chain_excluded_steps": chain_excluded,
        "def10_chain_excluded_rate": chain_excluded / max(chain_steps, 1),
        "mean_estimate_size": size / max(checked, 1),
    }


def fit_window(scenario: Any, bands: Bands, windows: tuple[float, ...] = WINDOWS) -> tuple[Bands, list[dict]]:
    """The detection window for ``bands`` from the recorded drivers: among the candidate windows
    (multiples of ``scenario.dt``) whose estimator never excluded the labelled mode on the steps
    where the labels follow the chain (Def. 10 (i) on data, :func:`check_drivers`), the one with
    the smallest mean estimate size (the most informative); the thresholds do not depend on it.
    Returns the bands with that window and one row per candidate (``window``, the check's counts,
    ``mean_estimate_size``). Without an admissible candidate the bands keep their window."""
    import dataclasses

    from hmhs.tolerances import steps_of

    rows, best = [], None
    for w in windows:
        if steps_of(w, scenario.dt) is None:
            continue
        b = dataclasses.replace(bands, window=float(w))
        d = check_drivers(scenario, b)
        rows.append({"window": float(w), **{k: d[k] for k in (
            "def10_chain_steps", "def10_chain_excluded_steps", "def10_excluded_steps", "def10_checked_steps",
            "mean_estimate_size")}})
        if d["def10_chain_excluded_steps"] == 0 and (best is None or d["mean_estimate_size"] < best[1]):
            best = (b, d["mean_estimate_size"])
    return (bands if best is None else best[0]), rows
