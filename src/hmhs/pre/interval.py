"""Exact Pre for rectangular differential inclusions on the line.

Each mode ``q`` has the scalar dynamics ``ẋ = b_q·u + d`` with ``u ∈ [u_low, u_high]`` and
``d ∈ [d_low_q, d_high_q]``. Under an estimate ``q̂`` (the mode switching arbitrarily inside it,
Def. 10 (iii)) the velocity set for a control value ``u`` is ``[lo(u), hi(u)]`` with
``lo(u) = min_q (b_q u + d_low_q)`` and ``hi(u) = max_q (b_q u + d_high_q)``.

``Pre(q̂, S)`` (Def. 17) for a closed finite union of intervals ``S`` is then exact:

- ``A = max_u lo(u)``: the controller can guarantee ``ẋ ≥ A``; ``B = min_u hi(u)``: it can
  guarantee ``ẋ ≤ B``. ``lo`` is concave and ``hi`` convex piecewise linear, so both extrema are
  attained at the ends of the control interval or at a crossing of two mode lines.
- The unbounded gap left of ``S`` is captured iff ``B > 0`` (every ``u`` lets the disturbance
  push right at a rate ``≥ B``; otherwise some ``u`` makes ``x`` non-increasing).
- The unbounded gap right of ``S`` is captured iff ``A < 0``.
- A bounded gap is safe iff ``A ≥ 0`` and ``B ≤ 0`` (the controller can both hold ``x``
  non-decreasing and non-increasing, and so keep it near the middle of the gap); otherwise the
  disturbance pushes ``x`` across at a rate bounded away from zero.

This is a small but genuine game: it is the reference ("independently computable Pre") on which
Alg. 1, the abstraction and Lemma 1 are tested, and the Pre of the Example 2 instance.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from hmhs.errors import ModelError, SetError, field_error
from hmhs.sets import Box, BoxUnion, Set, interval_union


@dataclass(frozen=True)
class IntervalMode:
    """One mode's scalar dynamics ``ẋ = gain·u + d``, ``d ∈ [d_low, d_high]``."""

    gain: float
    d_low: float
    d_high: float

    def __post_init__(self) -> None:
        for name in ("gain", "d_low", "d_high"):
            if not np.isfinite(getattr(self, name)):
                raise field_error(ModelError, name, "must be finite", getattr(self, name))
        if self.d_low > self.d_high:
            raise field_error(ModelError, "d_low", "must be <= d_high", (self.d_low, self.d_high))


def _intervals(target: Set) -> list[tuple[float, float]]:
    if target.dim != 1:
        raise field_error(SetError, "target", "interval Pre works on 1-D sets", target.dim)
    if isinstance(target, BoxUnion):
        return list(target.intervals())
    if isinstance(target, Box):
        return [] if target.is_empty() else [(float(target.lower[0]), float(target.upper[0]))]
    raise field_error(SetError, "target", "interval Pre needs a Box or BoxUnion", type(target).__name__)


class IntervalPre:
    """The exact operator ``Pre(q̂, S)`` for rectangular inclusions on the line.

    Calling ``pre(modes, target)`` returns ``Pre(q̂, target)`` as a 1-D ``BoxUnion``.

    Parameters
    ----------
    modes : mapping name -> IntervalMode
    u_low, u_high : float
        The control interval ``U``.
    """

    def __init__(self, modes: Mapping[str, IntervalMode], u_low: float, u_high: float) -> None:
        if not modes:
            raise field_error(ModelError, "modes", "must hold at least one mode")
        if not (np.isfinite(u_low) and np.isfinite(u_high)) or u_low > u_high:
            raise field_error(ModelError, "u_low", "must be finite and <= u_high", (u_low, u_high))
        self.modes = dict(modes)
        self.u_low = float(u_low)
        self.u_high = float(u_high)

    def _candidates(self, lines: list[tuple[float, float]]) -> np.ndarray:
        us = [self.u_low, self.u_high]
        for (g1, c1), (g2, c2) in combinations(lines, 2):
            if g1 != g2:
                u = (c2 - c1) / (g1 - g2)
                if self.u_low <= u <= self.u_high:
                    us.append(u)
        return np.asarray(us)

    def guarantees(self, estimate: frozenset[str]) -> tuple[float, float]:
        """``(A, B)``: the best guaranteed rightward rate ``max_u lo(u)`` and leftward ``min_u hi(u)``."""
        unknown = sorted(set(estimate) - set(self.modes))
        if not estimate or unknown:
            raise field_error(
                ModelError, "modes", f"must be a non-empty subset of {sorted(self.modes)}", sorted(estimate)
            )
        chosen = [self.modes[q] for q in sorted(estimate)]
        low_lines = [(m.gain, m.d_low) for m in chosen]
        high_lines = [(m.gain, m.d_high) for m in chosen]
        u_lo = self._candidates(low_lines)
        u_hi = self._candidates(high_lines)
        lo = np.min([g * u_lo + c for g, c in low_lines], axis=0)
        hi = np.max([g * u_hi + c for g, c in high_lines], axis=0)
        return float(lo.max()), float(hi.min())

    def __call__(self, estimate: frozenset[str], target: Set) -> BoxUnion:
        """``Pre(q̂, target)`` (Def. 17), exact."""
        parts = sorted(_intervals(target))
        merged: list[tuple[float, float]] = []
        for lo, hi in parts:
            if merged and lo <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], hi))
            else:
                merged.append((lo, hi))
        if not merged:
            return interval_union()
        a, b = self.guarantees(frozenset(estimate))
        result: list[tuple[float, float]] = []
        left = -np.inf if b > 0 else merged[0][0]
        for (_lo, hi), nxt in zip(merged, [*merged[1:], None], strict=True):
            if nxt is None:
                result.append((left, np.inf if a < 0 else hi))
            elif a >= 0 and b <= 0:
                result.append((left, hi))
                left = nxt[0]
            # otherwise the bounded gap is captured: keep extending the current interval
        return interval_union(*result)
