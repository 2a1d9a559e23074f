"""Generic least-restrictive supervisor on grid capture sets (eq. (3), Thm. 2, on a grid).

For any system whose capture sets ``Ĉ_q̂`` were computed by the grid Pre (``hmhs.pre.grid``,
set-sound cell results), at each sampling instant with state ``x`` and estimate ``q̂``:

1. The driver's ``u_d`` passes unchanged when it is *admissible*: held for one sampling period
   ``dt``, for every disturbance and every mode signal inside ``q̂``, the tube avoids ``Bad`` and
   the state at ``dt`` lies in cells outside ``Ĉ_q̂`` (or in a declared safe state). This is the
   sampled form of eq. (3): ``u`` keeps the state in the safe set ``L_q̂ = X \\ Ĉ_q̂``.
2. Otherwise the admissible control sample nearest to ``u_d`` (Euclidean) is used.
3. If no sample is admissible over one period (the state is in a safe cell, but every short-step
   successor box meets a cell that is only *possibly* captured), the supervisor falls back to the
   certificate of the grid fixed point: a control sample admissible over the certificate step
   (the Pre's own ``dt``) exists for every point of a safe cell; it is committed for that whole
   step (a *plan*), after which the state is again in a safe cell.

Guarantee (induction over the decisions): if the initial state is outside ``Ĉ_q̂`` (in a safe
cell), the estimate is correct (Def. 10 (i)) and only moves to estimates with smaller capture
sets (``R̂(q̂, y) ⊆ Reach(q̂)``, Def. 10 (ii), Prop. 5 (iv)), then no disturbance and no mode
sequence drives the state into ``Bad``, at the samples or between them. ``certified`` is False
only when the state was already inside ``Ĉ_q̂`` (no guarantee; the nearest sample is returned).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, StateError, field_error
from hmhs.pre.grid import GridPre
from hmhs.sets import GridSet

__all__ = ["GridDecision", "GridSupervisor"]


@dataclass(frozen=True)
class GridDecision:
    """One decision: the input to hold for the next period, whether ``u_d`` was refused, whether
    the input is certified safe (False only from inside the capture set), and the remaining time
    of a committed plan (0 when none)."""

    u: np.ndarray
    overridden: bool
    certified: bool
    plan_left: float = 0.0


class GridSupervisor:
    """Sampled least-restrictive supervisor on grid capture sets (module docstring).

    Parameters
    ----------
    pre : GridPre
        The operator that computed the capture sets (its ``dt`` is the certificate step).
    capture : mapping estimate -> GridSet
        Set-sound capture sets ``Ĉ_q̂`` (``pre(modes, target)`` results, e.g. via
        :func:`hmhs.capture.capture_sets`).
    dt : float, optional
        Sampling period (default: the certificate step). Must divide into it: ``dt <= pre.dt``.
    substeps : int
        Tube boxes per sampling period.
    """

    def __init__(
        self, pre: GridPre, capture: Mapping[Any, GridSet], dt: float | None = None, substeps: int = 4
    ) -> None:
        if not isinstance(pre, GridPre):
            raise field_error(ConfigError, "pre", "must be a hmhs.pre.grid.GridPre", type(pre).__name__)
        self.pre = pre
        self.capture = {}
        for key, value in capture.items():
            if not isinstance(value, GridSet) or value.grid != pre.settings.grid:
                raise field_error(
                    ConfigError, f"capture[{sorted(key)}]", "must be a GridSet on the Pre's grid", value
                )
            self.capture[frozenset(key)] = value
        step = pre.settings.dt if dt is None else float(dt)
        if not (np.isfinite(step) and 0 < step <= pre.settings.dt):
            raise field_error(ConfigError, "dt", f"must be in (0, certificate step {pre.settings.dt}]", dt)
        ratio = pre.settings.dt / step
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise field_error(ConfigError, "dt", f"must divide the certificate step {pre.settings.dt}", dt)
        self.dt = step
        self._short = pre if step == pre.settings.dt else pre.with_step(step, substeps)
        self._plan: tuple[np.ndarray, float] | None = None

    def reset(self) -> None:
        """Forget a committed plan (new episode)."""
        self._plan = None

    def _capture(self, estimate: Iterable[str]) -> GridSet:
        key = frozenset(estimate)
        if key not in self.capture:
            raise field_error(
                ConfigError,
                "estimate",
                f"has no capture set; known {[sorted(k) for k in self.capture]}",
                sorted(key),
            )
        return self.capture[key]

    def decide(self, estimate: Iterable[str], x: Any, u_desired: Any) -> GridDecision:
        """The input to hold for the next ``dt`` (passes ``u_desired`` iff admissible)."""
        cap = self._capture(estimate)
        ud = np.atleast_1d(np.asarray(u_desired, dtype=float))
        m = self.pre.system.control_dim
        if ud.shape != (m,) or not np.all(np.isfinite(ud)):
            raise field_error(StateError, "u_desired", f"must be {m} finite numbers", ud.tolist())
        x = np.asarray(x, dtype=float)
        n = self.pre.settings.grid.dim
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise field_error(StateError, "x", f"must be one finite state of shape ({n},)", x.tolist())
        if self._plan is not None:
            u, left = self._plan
            left -= self.dt
            self._plan = (u, left) if left > 1e-12 * self.pre.settings.dt else None
            return GridDecision(u.copy(), bool(np.any(u != ud)), True, max(left, 0.0))
        cand = np.vstack([ud[None], self.pre.controls])
        ok = self._short.admissible(estimate, cap, x, controls=cand)
        if ok[0]:
            return GridDecision(ud, False, True)
        samples = self.pre.controls
        order = np.argsort(np.linalg.norm(samples - ud, axis=1), kind="stable")
        for i in order:
            if ok[1 + i]:
                return GridDecision(samples[i].copy(), True, True)
        if self._short is not self.pre:
            full = self.pre.admissible(estimate, cap, x)
            for i in order:
                if full[i]:
                    left = self.pre.settings.dt - self.dt
                    self._plan = (samples[i].copy(), left) if left > 0 else None
                    return GridDecision(samples[i].copy(), True, True, left)
        return GridDecision(samples[order[0]].copy(), True, False)
