"""Set-membership mode estimation for the intersection: the information state of Def. 7, exactly.

The moving-average rule of Sec. VIII (:class:`hmhs.examples.intersection.MovingAverageRule`) rules
a mode out only when the average acceleration over a window T leaves that mode's range. The rule
here updates the information state q̄(η(t_k)) of Def. 7 at every sample from the measured speed
change of vehicle 2 over the last sampling period, and rules a mode out as soon as no admissible
run of H reproduces the measurement.

Derivation (vehicle 2 of eq. (2): v̇2 = βq + d, |d| <= d̄, speed saturated to [vmin, vmax]; the
mode chain a -> c -> b with βb < βc < βa; one sampling period [t_k, t_k + h], v0 = v2(t_k),
v1 = v2(t_k + h)). Write V(v0, α) for the exact speed after h under the constant acceleration
α, saturation included (``hmhs.pre.order.advance``).

1. Fix a mode path during the step: the mode starts in q, ends in q' (q' reachable from q along
   the chain), and switches at arbitrary instants inside the step (a -> c -> b within one step
   included). The acceleration signal is any measurable α(t) in [β_{q(t)} − d̄, β_{q(t)} + d̄].
2. The saturated speed dynamics is scalar and order preserving in the input (comparison theorem;
   the saturation is a monotone projection), so v1 under any admissible signal lies between
   v1 under the pointwise smallest and the pointwise largest admissible signal.
3. Over all paths from q to q', since β decreases along the chain, the pointwise smallest signal
   is β_{q'} − d̄ throughout (all switches at t_k+), the largest β_q + d̄ throughout (all switches
   at t_{k+1}). Every value in between is attained: the path "q until τ, then q'" with
   d = +d̄ before τ and d = −d̄ after gives a v1 continuous in τ ∈ [0, h] that runs from
   V(v0, β_{q'} − d̄) to V(v0, β_q + d̄) (intermediate value theorem). Hence the set of v1
   reproducible by some run that starts the step in q and ends it in q' is exactly the interval
   [V(v0, β_{q'} − d̄), V(v0, β_q + d̄)].
4. Information-state recursion (Def. 7, sampled data, the mode dynamics being Markov in
   (q, v2)): q̄_{k+1} = {q' : some q ∈ q̄_k with q' ∈ Reach(q) and v1 in that interval}. The
   upper bound only depends on the start mode and is largest for the first mode of q̄_k; on data
   produced by H it always holds for the true start mode, so on consistent data
   q̄_{k+1} = q̄_k ∩ {q' : v1 >= V(v0, β_{q'} − d̄)}. The lower bound V(v0, β_{q'} − d̄) decreases
   along the chain, so the set kept is an up-set of the chain: q̄_k is always closed under Reach
   (Def. 5), i.e. one of {a,b,c}, {c,b}, {b}, the estimator modes of Sec. VIII. The rule emits
   y_b when c fails the test (then a fails too), y_cb when only a fails, ε otherwise; the
   estimator's R̂ intersects, since it never moves back up.
5. Correctness (Def. 10 (i)): the true mode passes its test by step 3, and the guard band g of
   ``hmhs.tolerances`` (a measurement must miss a bound by more than g before a mode is ruled
   out) keeps floating-point rounding of v1 from ruling it out. Exactness: a measurement that
   misses V(v0, β_{q'} − d̄) by more than g cannot be produced in q' (step 2), and the bound itself
   is attained (d = −d̄ held over the step), so no correct rule based on Δv2 alone can rule out
   more, except within the guard band.

Example: unsaturated, h = 0.1 s, d̄ = 0.4, βa = 0.6: mode a is ruled out by a single step whose
average acceleration is below βa − d̄ = 0.2 (the moving average needs β(t) < 0 over a 1 s window).

What is not used: the position p2 (its change over a step also constrains the path) and the
upper bound, which is only checked: :attr:`SetMembershipRule.inconsistent` flags episodes whose
data no run of H reproduces (a model violation, e.g. a disturbance larger than d̄); there the
rule keeps ruling modes out by the lower bounds only, and the estimate never moves back up
(Def. 10 (ii)).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hmhs import tolerances
from hmhs.detection import observed_speeds
from hmhs.errors import EstimatorError, StateError, field_error
from hmhs.examples.intersection import MODES, Y_B, Y_CB, IntersectionParams, _params, agents

if TYPE_CHECKING:
    from hmhs.estimator import Estimator

__all__ = ["SetMembershipRule", "speed_bounds"]


def speed_bounds(
    v0: np.ndarray, start: str, end: str, params: IntersectionParams | None = None, h: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Exact set of speeds reachable after one sampling period along mode paths ``start`` -> ``end``.

    Step 3 of the module docstring: ``[V(v0, β_end − d̄), V(v0, β_start + d̄)]``, where the path
    starts the step in ``start``, ends it in ``end`` and may switch anywhere inside it.

    Parameters
    ----------
    v0 : array-like
        Speeds of vehicle 2 at the start of the step, in [vmin, vmax].
    start, end : str
        Modes, ``end`` reachable from ``start`` along the chain a -> c -> b.
    params : IntersectionParams, optional
    h : float, optional
        Step length (default ``params.dt``), ``> 0``.

    Returns
    -------
    (low, high) : ndarray
        Bounds of the reachable speeds, shape of ``v0``.
    """
    from hmhs.pre.order import advance

    p = _params(params)
    h = p.dt if h is None else float(h)
    if not h > 0:
        raise field_error(StateError, "h", "must be > 0", h)
    for name, q in (("start", start), ("end", end)):
        if q not in MODES:
            raise field_error(EstimatorError, name, f"must be one of {MODES}", q)
    if MODES.index(end) < MODES.index(start):
        raise field_error(EstimatorError, "end", f"must be reachable from start = {start!r}", end)
    v = np.asarray(v0, dtype=float)
    _, agent2 = agents(p)
    zero = np.zeros_like(v)
    lo = advance(agent2, zero, v, np.full_like(v, p.beta[end] - p.d_bar), np.full_like(v, h))[1]
    hi = advance(agent2, zero, v, np.full_like(v, p.beta[start] + p.d_bar), np.full_like(v, h))[1]
    return lo, hi


class SetMembershipRule:
    """Exact information-state update (Def. 7) as a ``hmhs.estimator.DetectionRule``.

    Plugged into the Sec. VIII estimator (``hmhs.examples.intersection.estimator``) through
    ``OnlineEstimate``. At each sample, with v0 and v1 the last two measured speeds of vehicle 2:

    - y_b  if v1 < V(v0, βc − d̄) − g   (a and c ruled out),
    - y_cb if v1 < V(v0, βa − d̄) − g   (a ruled out),
    - ε    otherwise, and at the first sample,

    with V the exact saturated speed after one period under a constant acceleration and
    g = ``tolerances.guard(vmax, atol=EVENT_GUARD)``. The derivation, correctness (Def. 10 (i))
    and exactness are in the module docstring.

    Parameters
    ----------
    params : IntersectionParams, optional
        Model of vehicle 2 (βq, d̄, speed limits) and the sampling period dt.
    estimator : Estimator, optional
        Only used to look up the event indices of y_cb and y_b (default 1 and 2).

    Attributes
    ----------
    inconsistent : np.ndarray of bool
        Per episode: some measurement was outside every interval of step 3 (no run of H with
        |d| <= d̄ reproduces the data: the model is violated).
    info_state : np.ndarray of int
        Per episode, index into ``MODES`` of the first mode still in the information state
        (0: {a,c,b}, 1: {c,b}, 2: {b}).
    """

    def __init__(self, params: IntersectionParams | None = None, estimator: Estimator | None = None):
        self.params = _params(params)
        p = self.params
        self.guard = tolerances.guard(p.vmax, atol=tolerances.EVENT_GUARD)
        if estimator is None:
            self.y_cb, self.y_b = 1, 2
        else:
            self.y_cb, self.y_b = estimator.event_index(Y_CB), estimator.event_index(Y_B)
        _, self._agent2 = agents(p)
        # lower (β_q − d̄) and upper (β_q + d̄) constant accelerations per mode, chain order
        self._low = np.array([p.beta[q] - p.d_bar for q in MODES])
        self._high = np.array([p.beta[q] + p.d_bar for q in MODES])
        self.batch = 0
        self._prev: np.ndarray | None = None
        self.inconsistent = np.zeros(0, dtype=bool)
        self.info_state = np.zeros(0, dtype=np.int64)

    def reset(self, batch: int) -> None:
        """Forget the history; the next observation is taken at t = 0 (info state Reach(q̄o))."""
        if isinstance(batch, bool) or int(batch) != batch or batch < 1:
            raise field_error(EstimatorError, "batch", "must be a positive integer", batch)
        self.batch = int(batch)
        self._prev = None
        self.inconsistent = np.zeros(self.batch, dtype=bool)
        self.info_state = np.zeros(self.batch, dtype=np.int64)

    def _after(self, v0: np.ndarray, accel: float) -> np.ndarray:
        from hmhs.pre.order import advance

        n = v0.shape[0]
        return advance(self._agent2, np.zeros(n), v0, np.full(n, accel), np.full(n, self.params.dt))[1]

    def events(self, observation: np.ndarray) -> np.ndarray:
        """Event indices (batch,) for the newest sample.

        Parameters
        ----------
        observation : np.ndarray
            States (batch, 4) = (p1, v1, p2, v2) at the current sample, or speeds v2 (batch,).
        """
        v2 = observed_speeds(self, observation)
        out = np.zeros(self.batch, dtype=np.int64)
        prev, self._prev = self._prev, v2.copy()
        if prev is None:
            return out
        g = self.guard
        out_a = v2 < self._after(prev, self._low[0]) - g  # a cannot end the step
        out_c = v2 < self._after(prev, self._low[1]) - g  # neither a nor c can
        out_b = v2 < self._after(prev, self._low[2]) - g  # no mode can: model violated
        out[out_a] = self.y_cb
        out[out_c] = self.y_b
        # upper bound of step 3 for the first mode still possible at the start of the step
        first = self.info_state
        high = np.empty(self.batch)
        for j in range(len(MODES)):
            m = first == j
            if np.any(m):
                high[m] = self._after(prev[m], self._high[j])
        self.inconsistent |= out_b | (v2 > high + g)
        self.info_state = np.maximum(first, np.where(out_c, 2, np.where(out_a, 1, 0)))
        return out
