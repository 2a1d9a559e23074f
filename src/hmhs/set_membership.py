"""Set-membership mode estimation on a mode chain: the information state of Def. 7, exactly.

The moving-average rule of Sec. VIII (:class:`hmhs.detection.MovingAverageThresholdRule`) rules
a mode out only when the average acceleration over a window T leaves that mode's range. The rule
here updates the information state q̄(η(t_k)) of Def. 7 at every sample from the measured speed
change of the hidden-mode agent over the last sampling period, and rules a mode out as soon as no
admissible run of H reproduces the measurement.

It applies to any agent whose hidden modes form a chain q_0 -> q_1 -> ... -> q_{m-1} with strictly
decreasing nominal accelerations β (the paper's a -> c -> b, βa > βc > βb, is the case m = 3;
``hmhs.examples.intersection.set_membership_rule`` builds it for the paper's model). Below, the
derivation is written for that chain; it holds word for word for any m (a = q_0, c = q_1, ...).

Derivation (vehicle 2 of eq. (2): v̇2 = βq + d, |d| <= d̄, speed saturated to [vmin, vmax]; the
mode chain a -> c -> b with βb < βc < βa; one sampling period [t_k, t_k + h], v0 = v2(t_k),
v1 = v2(t_k + h)). Write V(v0, α) for the exact speed after h under the constant acceleration
α, saturation included (``hmhs.kinematics.advance``).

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
   (Def. 5), i.e. one of {a,b,c}, {b,c}, {b}, the estimator modes of Sec. VIII. The rule emits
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

Speed errors (``docs/noise.md``). With readings v̂ = v2 + e, |e| <= ē_v, the true speeds satisfy
v0 >= max(v̂0 − ē_v, vmin) and v1 <= v̂1 + ē_v, and V is nondecreasing in v0 (order
preservation), so a mode q' that ends the step satisfies v̂1 >= V(max(v̂0 − ē_v, vmin), β_{q'} −
d̄) − ē_v. The rule with ``speed_error = ē_v`` rules q' out only when this fails by more than g:
correct (Def. 10 (i)) for every error sequence within the bound; no longer exact (the information
state of Def. 7 would need the joint history of errors). The allowance 2 ē_v acts over one
period h, so this rule needs a larger speed change than the moving average, which spreads 2 ē_v
over T. The upper test becomes v̂1 > V(min(v̂0 + ē_v, vmax), β_q + d̄) + ē_v + g.

What is not used: the position p2 (its change over a step also constrains the path) and the
upper bound, which is only checked: :attr:`SetMembershipRule.inconsistent` flags episodes whose
data no run of H reproduces (a model violation, e.g. a disturbance larger than d̄); there the
rule keeps ruling modes out by the lower bounds only, and the estimate never moves back up
(Def. 10 (ii)).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs.detection import observed_speeds
from hmhs.errors import EstimatorError, field_error

__all__ = ["SetMembershipRule"]


class SetMembershipRule:
    """Exact information-state update (Def. 7) as a ``hmhs.estimator.DetectionRule``.

    The agent's hidden modes form a chain q_0 -> ... -> q_{m-1} with strictly decreasing nominal
    accelerations ``betas``; the estimator modes are the suffixes {q_j, ..., q_{m-1}} (the sets
    closed under Reach, step 4 of the module docstring). At each sample, with v0 and v1 the last
    two measured speeds, the rule emits ``events[j - 1]`` for the largest j >= 1 with

        v1 < V(v0, β_{j-1} − d̄) − g      (q_0, ..., q_{j-1} ruled out),

    and ε when there is none and at the first sample; V is the exact saturated speed after one
    period under a constant acceleration and g = ``tolerances.guard(vmax, atol=EVENT_GUARD)``.
    For the paper's chain a -> c -> b: y_cb if v1 < V(v0, βa − d̄) − g, y_b if
    v1 < V(v0, βc − d̄) − g. The derivation, correctness (Def. 10 (i)) and exactness are in the
    module docstring.

    Parameters
    ----------
    agent : LongitudinalDynamics
        The hidden-mode agent's longitudinal model (input = acceleration: k1 = 1, k2 = k3 = 0 in
        the paper; speed limits used by the exact step ``hmhs.kinematics.advance``).
    betas : sequence of float
        Nominal accelerations along the chain, strictly decreasing (m >= 1 entries).
    d_bar : float
        Disturbance bound, |d| <= d̄, > 0.
    dt : float
        Sampling period h, > 0.
    events : sequence of int
        ``m − 1`` estimator event indices (``Estimator.event_index``): ``events[j − 1]`` moves the
        estimate to {q_j, ..., q_{m-1}}.
    speed_error : float
        ``ē_v``, bound of the speed reading errors (m/s; module docstring). Default 0: exact.

    Attributes
    ----------
    inconsistent : np.ndarray of bool
        Per episode: some measurement was outside every interval of step 3 (no run of H with
        |d| <= d̄ reproduces the data: the model is violated).
    info_state : np.ndarray of int
        Per episode, index of the first mode of the chain still in the information state.

    Examples
    --------
    The paper's vehicle 2 (a -> c -> b, β = 0.6, 0, −0.6, d̄ = 0.4): coasting with d = +0.1
    raises the speed by 0.01 m/s per step, less than mode a's least 0.02, so the first step
    rules a out (event 1 = y_cb).

    >>> from hmhs.kinematics import LongitudinalDynamics
    >>> rule = SetMembershipRule(LongitudinalDynamics(2.0, 30.0), [0.6, 0.0, -0.6], 0.4, 0.1, [1, 2])
    >>> rule.reset(1)
    >>> rule.events(np.array([10.0])).tolist(), rule.events(np.array([10.01])).tolist()
    ([0], [1])
    """

    def __init__(self, agent: Any, betas: Sequence[float], d_bar: float, dt: float,
                 events: Sequence[int], speed_error: float = 0.0) -> None:
        b = np.asarray(betas, dtype=float)
        if b.ndim != 1 or b.size < 1 or not np.all(np.isfinite(b)):
            raise field_error(EstimatorError, "betas", "must be a non-empty sequence of finite numbers",
                              list(np.atleast_1d(b)))
        if np.any(np.diff(b) >= 0):
            raise field_error(EstimatorError, "betas", "must decrease strictly along the mode chain",
                              b.tolist())
        for name, v in (("d_bar", d_bar), ("dt", dt)):
            if not (np.isfinite(float(v)) and float(v) > 0):
                raise field_error(EstimatorError, name, "must be finite and > 0", v)
        ev = [int(e) for e in events]
        if len(ev) != b.size - 1:
            raise field_error(EstimatorError, "events", f"must hold {b.size - 1} event indices "
                              "(one per suffix of the chain after the first)", list(events))
        self.agent = agent
        self.betas = b
        self.d_bar = float(d_bar)
        self.dt = float(dt)
        self.event_ids = ev
        e = float(speed_error)
        if not (np.isfinite(e) and e >= 0):
            raise field_error(EstimatorError, "speed_error", "must be finite and >= 0 (m/s)", speed_error)
        self.speed_error = e
        self.guard = tolerances.guard(agent.vmax, atol=tolerances.EVENT_GUARD)
        # lower (β_q − d̄) and upper (β_q + d̄) constant accelerations per mode, chain order
        self._low = b - self.d_bar
        self._high = b + self.d_bar
        self.batch = 0
        self._prev: np.ndarray | None = None
        self.inconsistent = np.zeros(0, dtype=bool)
        self.info_state = np.zeros(0, dtype=np.int64)

    def speed_bounds(self, v0: Any, start: int, end: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact set of speeds reachable after one period along mode paths ``start`` -> ``end``.

        Step 3 of the module docstring: ``[V(v0, β_end − d̄), V(v0, β_start + d̄)]``, where the
        path starts the step in mode ``start``, ends it in ``end`` (chain indices) and may
        switch anywhere inside it.

        Raises
        ------
        EstimatorError
            ``start``/``end`` not chain indices with ``start <= end`` (``end`` reachable).
        """
        m = self.betas.size
        for name, j in (("start", start), ("end", end)):
            if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < m:
                raise field_error(EstimatorError, name, f"must be a mode index in [0, {m - 1}]", j)
        if end < start:
            raise field_error(EstimatorError, "end", f"must be reachable from start = {start!r}", end)
        v = np.asarray(v0, dtype=float)
        return self._after(v, self._low[end]), self._after(v, self._high[start])

    def reset(self, batch: int) -> None:
        """Forget the history; the next observation is taken at t = 0 (info state Reach(q̄o))."""
        if isinstance(batch, bool) or int(batch) != batch or batch < 1:
            raise field_error(EstimatorError, "batch", "must be a positive integer", batch)
        self.batch = int(batch)
        self._prev = None
        self.inconsistent = np.zeros(self.batch, dtype=bool)
        self.info_state = np.zeros(self.batch, dtype=np.int64)

    def _after(self, v0: np.ndarray, accel: float) -> np.ndarray:
        from hmhs.kinematics import advance

        v0 = np.asarray(v0, dtype=float)
        return advance(self.agent, np.zeros_like(v0), v0, np.full_like(v0, accel),
                       np.full_like(v0, self.dt))[1]

    def events(self, observation: np.ndarray) -> np.ndarray:
        """Event indices (batch,) for the newest sample.

        Parameters
        ----------
        observation : np.ndarray
            States (batch, 4) = (p1, v1, p2, v2) at the current sample, or the agent's speeds
            (batch,).
        """
        v2 = observed_speeds(self, observation)
        out = np.zeros(self.batch, dtype=np.int64)
        prev, self._prev = self._prev, v2.copy()
        if prev is None:
            return out
        e = self.speed_error
        g = self.guard + e  # the newest reading may be low by ē_v
        lo_v, hi_v = self.agent.vmin, self.agent.vmax
        # the older reading may be high (low) by ē_v: lower (upper) bounds start from the
        # lowest (highest) true speed it allows
        start = np.clip(prev - e, lo_v, hi_v) if e > 0 else prev
        top = np.clip(prev + e, lo_v, hi_v) if e > 0 else prev
        m = self.betas.size
        ruled = np.zeros(self.batch, dtype=np.int64)  # modes 0..ruled-1 cannot end the step
        for j in range(1, m + 1):
            fails = v2 < self._after(start, self._low[j - 1]) - g
            ruled[fails] = j
            if j < m:
                out[fails] = self.event_ids[j - 1]
        # upper bound of step 3 for the first mode still possible at the start of the step
        first = self.info_state
        high = np.empty(self.batch)
        for j in range(m):
            sel = first == j
            if np.any(sel):
                high[sel] = self._after(top[sel], self._high[j])
        self.inconsistent |= (ruled == m) | (v2 > high + g)  # no mode fits: model violated
        self.info_state = np.maximum(first, np.minimum(ruled, m - 1))
        return out
