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

from hmhs.errors import ConfigError, SetError, StateError, field_error
from hmhs.pre.grid import GridPre, box_counts, boxes_inside, prefix_sum, target_parts
from hmhs.sets import GridSet, Set
from hmhs.supervisor.order import SupervisorDecision

__all__ = ["GridDecision", "GridSupervisor", "admissible"]


def admissible(
    pre: GridPre,
    modes: Iterable[str],
    capture: GridSet,
    x: Any,
    controls: Any = None,
    target: Set | None = None,
    hold: bool = True,
) -> np.ndarray:
    """Which inputs, held for ``dt`` from the point ``x``, keep the state out of ``capture``.

    For the grid supervisor (Thm. 2 on the grid): input ``u`` is admissible when, for every
    disturbance and mode signal inside ``modes``, the tube over ``[0, dt]`` avoids ``target``
    (default: the system's ``Bad``; Box parts exactly, grid parts by cells) and the state at
    ``dt`` lies in cells outside ``capture`` or in a declared safe state. Then the state after
    the step is again in a safe cell, so a certified input exists at the next step.

    Parameters
    ----------
    modes : iterable of str
        The current estimate q̂ (its modes switch arbitrarily, Def. 10 (iii)).
    capture : GridSet
        A set-sound capture set on the settings grid (from ``pre(modes, target)``).
    x : array (n,)
        The current state.
    controls : array (k, m), optional
        Inputs to test (default: ``pre.controls``).
    target : Set, optional
        What the tube must avoid (default ``system.unsafe``).
    hold : bool
        With ``pre.settings.hold_horizon`` set, an input is also admissible when holding it
        *for ever* from ``x`` is certified safe (:meth:`GridPre.hold_certificate` from the point).

    Returns
    -------
    bool array (k,)
    """
    key = pre.check_modes(modes)
    g = pre.settings.grid
    if not isinstance(capture, GridSet) or capture.grid != g:
        raise field_error(SetError, "capture", "must be a GridSet on the settings grid", capture)
    x = np.asarray(x, dtype=float)
    if x.shape != (g.dim,) or not np.all(np.isfinite(x)):
        raise field_error(StateError, "x", f"must be one finite state of shape ({g.dim},)", x.shape)
    ctl = pre.controls if controls is None else np.atleast_2d(np.asarray(controls, dtype=float))
    if ctl.shape[1:] != (pre.system.control_dim,) or not np.all(np.isfinite(ctl)):
        raise field_error(
            StateError, "controls", f"must have shape (k, {pre.system.control_dim})", ctl.shape
        )
    boxes, tmask = target_parts(pre.system.unsafe if target is None else target, g)
    axes = tuple(range(g.dim))
    verts = pre.vertices(key)
    shape = np.asarray(g.shape, dtype=np.int64)
    tsum = prefix_sum(tmask) if tmask is not None else None
    blo = np.stack([b.lower for b in boxes]).astype(float) if boxes else None
    bhi = np.stack([b.upper for b in boxes]).astype(float) if boxes else None
    bad = np.zeros(ctl.shape[0], dtype=bool)
    # per-sample inflation for the control samples, the largest one for any other input
    t_succ, t_tube = pre.tolerance_vector(key)
    match = [np.flatnonzero(np.all(pre.controls == c, axis=1)) for c in ctl]
    pick = lambda t: np.stack([t[m[0]] if m.size else t.max(axis=0) for m in match])  # noqa: E731
    tol_succ, tol_tube = pick(t_succ), pick(t_tube)  # (k, n)
    tol = tol_tube[None, :, None, :, None] * np.array([-1.0, 1.0])
    tol_s = tol_succ[None, :, None, :, None] * np.array([-1.0, 1.0])

    def on_tube(k, tube):
        tube = tube + tol
        if boxes:
            lo = tube[..., 0][..., None, :]
            hi = tube[..., 1][..., None, :]
            hit = np.all((lo <= bhi) & (hi >= blo), axis=-1)  # (1, k, P, nbox)
            bad[:] |= np.any(hit, axis=(0, 2, 3))
        if tsum is not None:
            _, lo_i, hi_i, outside = pre.windows(axes, tube)
            cnt = box_counts(tsum, shape, lo_i, hi_i)
            bad[:] |= np.any((cnt > 0) & ~outside, axis=(0, 2))

    r0 = np.zeros(g.dim)
    if pre.settings.enclosure == "monotone":
        succ = pre.pass_monotone(axes, x[None], r0, verts, on_tube, ctl)
    else:
        succ = pre.pass_lipschitz(axes, x[None], r0, verts, on_tube, ctl)
    beyond, lo, hi, _ = pre.windows(axes, succ, tol_succ[None, :, None, :])
    cnt = box_counts(prefix_sum(np.asarray(capture.mask, dtype=bool)), shape, lo, hi)
    safe_in = np.zeros(beyond.shape, dtype=bool)
    sb_lo, sb_hi = pre.axis_bounds(axes)
    infl = np.clip(succ + tol_s, sb_lo[:, None], sb_hi[:, None])
    for sb in pre.settings.safe_states:
        safe_in |= boxes_inside(
            infl[..., 0], infl[..., 1], np.asarray(sb.lower, float), np.asarray(sb.upper, float)
        )
    piece_ok = safe_in | (~beyond & (cnt == 0))
    ok = (~bad & np.all(piece_ok, axis=2))[0]
    if hold:
        ok |= hold_admissible(pre, key, x, ctl, target)
    return ok




@dataclass(frozen=True)
class GridDecision(SupervisorDecision):
    """One decision: the input to hold for the next period, whether ``u_d`` was refused, whether
    the input is certified safe (False only from inside the capture set), and the remaining time
    of a committed plan (0 when none).

    ``u`` is a float for a system with one input, as every other supervisor's decision
    (``OrderSupervisor``, ``PlanSupervisor``), and an array ``(m,)`` for ``m > 1`` inputs.
    """

    u: float | np.ndarray
    overridden: bool
    certified: bool
    plan_left: float = 0.0

    def __post_init__(self) -> None:
        u = np.asarray(self.u, dtype=float)
        object.__setattr__(self, "u", float(u.reshape(-1)[0]) if u.size == 1 else u.copy())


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

    @staticmethod
    def _key(estimate: Iterable[str]) -> frozenset[str]:
        return frozenset(estimate)

    def _capture(self, estimate: Iterable[str]) -> GridSet:
        key = self._key(estimate)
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
        samples = self.pre.controls
        ok = admissible(self._short, estimate, cap, x, controls=np.vstack([ud[None], samples]), hold=False)
        if ok[0]:
            self._plan = None
            return GridDecision(ud, False, True, 0.0)
        # the hold certificate is tested only for inputs that are not admissible over one period
        # (the costly test, computed lazily: the same decisions as testing every input first);
        # held for ever, so against every mode the system can reach (Def. 5), not only the
        # current estimate: the plan may outlive estimate changes (Def. 10 (ii))
        hold = self.pre.settings.hold_horizon is not None
        reach = self.pre.system.reach(self._key(estimate)) if hold else None
        if hold and hold_admissible(self._short, reach, x, ud[None])[0]:
            # a hold-certified input becomes the plan to fall back on (safe for ever when held)
            self._plan = (ud.copy(), np.inf)
            return GridDecision(ud, False, True, np.inf)
        if self._plan is not None:
            u, left = self._plan
            left -= self.dt
            self._plan = (u, left) if left > 1e-12 * self.pre.settings.dt else None
            return GridDecision(u.copy(), bool(np.any(u != ud)), True, max(left, 0.0))
        order = np.argsort(np.linalg.norm(samples - ud, axis=1), kind="stable")
        held = np.zeros(samples.shape[0], dtype=bool)
        if hold:
            held = hold_admissible(self._short, reach, x, samples) & ~ok[1:]
        for i in order:
            if ok[1 + i] or held[i]:
                self._plan = (samples[i].copy(), np.inf) if held[i] else None
                return GridDecision(samples[i].copy(), True, True, np.inf if held[i] else 0.0)
        if self._short is not self.pre:
            full = admissible(self.pre, estimate, cap, x, hold=False)
            for i in order:
                if full[i]:
                    left = self.pre.settings.dt - self.dt
                    self._plan = (samples[i].copy(), left) if left > 0 else None
                    return GridDecision(samples[i].copy(), True, True, left)
        return GridDecision(samples[order[0]].copy(), True, False)


def hold_admissible(
    pre: GridPre, modes: Iterable[str], x: Any, controls: Any, target: Set | None = None
) -> np.ndarray:
    """Which ``controls``, held for ever from the point ``x``, are certified to avoid ``target``.

    :meth:`GridPre.hold_certificate` from a point (default target: the system's ``Bad``);
    all False when ``pre.settings.hold_horizon`` is None.
    """
    key = pre.check_modes(modes)
    ctl = np.atleast_2d(np.asarray(controls, dtype=float))
    if pre.settings.hold_horizon is None:
        return np.zeros(ctl.shape[0], dtype=bool)
    boxes, tmask = target_parts(pre.system.unsafe if target is None else target, pre.settings.grid)
    x = np.asarray(x, dtype=float)
    return pre.hold_certificate(key, x[None], np.zeros(x.shape[0]), ctl, boxes, tmask)[0]
