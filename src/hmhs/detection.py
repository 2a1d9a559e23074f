"""Detection rules: event generators that drive an estimator online (Def. 10, Sec. VIII).

A detection rule turns measured data into estimator events (``hmhs.estimator.DetectionRule``);
:class:`hmhs.estimator.OnlineEstimate` applies them. Correctness (Def. 10 (i): the true mode is
never ruled out) is a property of the rule's thresholds and is argued where the thresholds are
chosen (``hmhs.examples.intersection``, ``hmhs.config``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hmhs import tolerances
from hmhs._jit import njit
from hmhs.errors import EstimatorError, StateError, field_error

__all__ = ["MovingAverageThresholdRule", "SilentRule", "moving_average_event", "observed_speeds"]


def observed_speeds(rule: object, observation: np.ndarray) -> np.ndarray:
    """Vehicle 2's speeds ``(batch,)`` from states ``(batch, 4)`` or speeds ``(batch,)``.

    The shared input check of the speed-based rules: on the first call it resets ``rule`` to the
    observed batch size; afterwards the batch size must match; entries must be finite.
    """
    obs = np.asarray(observation, dtype=float)
    v2 = obs[..., 3] if obs.ndim == 2 and obs.shape[1] == 4 else obs
    if v2.ndim != 1:
        raise field_error(StateError, "observation", "must have shape (batch, 4) or (batch,)", obs.shape)
    if rule.batch == 0:
        rule.reset(v2.shape[0])
    if v2.shape[0] != rule.batch:
        raise field_error(StateError, "observation", f"must have batch size {rule.batch}", v2.shape[0])
    if not np.all(np.isfinite(v2)):
        raise field_error(StateError, "observation", "must be finite")
    return v2


class SilentRule:
    """A detection rule that never emits an event (ε): the estimate stays at its initial value.

    Used to run a supervisor without mode estimation (the capture set of the full uncertainty).
    """

    def __init__(self) -> None:
        self.batch = 0
        self.beta = np.empty(0)

    def reset(self, batch: int) -> None:
        """Prepare for ``batch`` runs."""
        self.batch = int(batch)
        self.beta = np.full(self.batch, np.nan)

    def events(self, observation: np.ndarray) -> np.ndarray:
        """ε for every run."""
        n = np.asarray(observation).shape[0]
        if self.batch == 0:
            self.reset(n)
        return np.zeros(n, dtype=np.int64)


@njit(cache=True)
def moving_average_event(v, old, window, th_idx, th_val, n_th, guard):
    """``(β, event)`` of :class:`MovingAverageThresholdRule` for one run: ``β = (v − old) / T``
    and, among the first ``n_th`` thresholds (descending, so a later one overrides), the event of
    the lowest ``θ`` with ``β < θ − guard``; 0 (ε) when there is none. The one implementation
    of the rule's test (also fused into ``hmhs.integrations.sumo``'s controller step)."""
    beta = (v - old) / window
    ev = 0
    for t in range(n_th):
        if beta < th_val[t] - guard:
            ev = th_idx[t]
    return beta, ev


@njit(cache=True)
def _moving_average_events(v, old, window, th_idx, th_val, guard, beta, out):
    for r in range(v.shape[0]):
        beta[r], out[r] = moving_average_event(v[r], old[r], window, th_idx, th_val, th_idx.shape[0],
                                               guard)


class MovingAverageThresholdRule:
    """Threshold detection rule on the moving-average acceleration (Sec. VIII, generalised).

    At every sample ``t_k = k dt`` it computes ``β(t_k) = (v2(t_k) − v2(t_k − T)) / T`` and emits,
    among the events whose threshold satisfies ``β < θ_y − g``, the one with the lowest ``θ_y``;
    ε when there is none, and always before a full window has been observed. ``g =
    tolerances.guard(vmax / T, atol=EVENT_GUARD)`` is the guard band of ``hmhs.tolerances``
    (``hmhs.examples.intersection.MovingAverageRule`` is this rule with the paper's thresholds
    ``y_cb: 0, y_b: −d̄``). Implements ``hmhs.estimator.DetectionRule``.

    Speed errors (``docs/noise.md``): with readings ``v̂ = v2 + e``, ``|e| <= ē_v``, the computed
    average is ``β̂ = β + (e(t) − e(t − T)) / T``, so ``|β̂ − β| <= 2 ē_v / T``. Every threshold is
    lowered by that bound (the side that keeps the true mode): an event fires only if
    ``β̂ < θ_y − g − 2 ē_v / T``, which implies ``β < θ_y − g``, so a threshold that is correct
    for exact readings (Def. 10 (i)) stays correct for every error sequence within the bound.
    ``ē_v = 0`` is the exact rule, bit for bit. A measurement delay does not change the
    argument: the estimate then concerns the mode at the reading's time, which is in the
    estimate's ``Reach`` from then on (the supervisor uses the bounds of ``Reach(q̂)``).

    Parameters
    ----------
    window : float
        ``T`` (s), a positive multiple of ``dt``.
    dt : float
        Sampling period.
    thresholds : sequence of (event index, threshold)
        Estimator event indices (``Estimator.event_index``) and their thresholds θ_y.
    vmax : float
        Vehicle 2's speed bound (scales the guard band).
    speed_error : float
        ``ē_v`` (m/s), the bound of the speed reading errors (default 0: exact readings).
    """

    def __init__(
        self, window: float, dt: float, thresholds: Sequence[tuple[int, float]], vmax: float,
        speed_error: float = 0.0,
    ) -> None:
        steps = tolerances.steps_of(window, dt)
        if steps is None:
            raise field_error(EstimatorError, "window", f"must be a positive multiple of dt = {dt!r}",
                              window)
        self.window = float(window)
        self.window_steps = steps
        # descending thresholds: a lower one, assigned later, overrides a higher one
        self.thresholds = sorted(((int(i), float(t)) for i, t in thresholds), key=lambda p: -p[1])
        self._th_idx = np.array([i for i, _ in self.thresholds], dtype=np.int64)
        self._th_val = np.array([t for _, t in self.thresholds], dtype=np.float64)
        ev = float(speed_error)
        if not (math.isfinite(ev) and ev >= 0):
            raise field_error(EstimatorError, "speed_error", "must be finite and >= 0 (m/s)", speed_error)
        self.speed_error = ev
        # rounding band plus the largest error of the average, 2 ē_v / T
        self.guard = tolerances.guard(float(vmax) / self.window, atol=tolerances.EVENT_GUARD)
        if ev > 0:
            self.guard += 2.0 * ev / self.window
        self.batch = 0
        self._history = np.empty((steps + 1, 0))
        self._count = 0
        self.beta = np.empty(0)

    def reset(self, batch: int) -> None:
        """Forget the history; the next observation is taken at t = 0."""
        if isinstance(batch, bool) or int(batch) != batch or batch < 1:
            raise field_error(EstimatorError, "batch", "must be a positive integer", batch)
        self.batch = int(batch)
        self._history = np.full((self.window_steps + 1, self.batch), np.nan)
        self._count = 0
        self.beta = np.full(self.batch, np.nan)

    def events(self, observation: np.ndarray) -> np.ndarray:
        """Event indices ``(batch,)`` for states ``(batch, 4)`` or speeds ``v2`` ``(batch,)``."""
        v2 = observed_speeds(self, observation)
        w = self.window_steps
        self._history[self._count % (w + 1)] = v2
        out = np.zeros(self.batch, dtype=np.int64)
        if self._count >= w:
            old = self._history[(self._count - w) % (w + 1)]
            self.beta = np.empty(self.batch)
            _moving_average_events(np.ascontiguousarray(v2, dtype=np.float64), old, self.window,
                                   self._th_idx, self._th_val, self.guard, self.beta, out)
        self._count += 1
        return out
