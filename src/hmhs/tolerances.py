"""The one tolerance policy of hmhs.

Safety decisions compare computed times and positions; floating-point error must never turn an
unsafe answer into a safe one. The policy is therefore one-sided: every comparison that decides
"safe" is made with a guard band in the conservative direction.

- ``TIME_ATOL`` / ``POSITION_ATOL``: absolute guard bands for occupancy-window comparisons.
  Windows of the two agents are treated as overlapping when they miss each other by less than
  this, so a state exactly on the capture-set boundary counts as captured (capture sets are
  closed sets, Def. 17).
- ``REL_TOL``: relative tolerance used together with the absolute one, ``atol + rtol * |value|``.
- ``EVENT_GUARD``: guard band on estimator event thresholds (a measured average acceleration
  must clear a threshold by this much before a mode is ruled out), so rounding in the measured
  signal cannot rule out the true mode (Def. 10 (i)).
"""

from __future__ import annotations

TIME_ATOL: float = 1e-9
POSITION_ATOL: float = 1e-9
REL_TOL: float = 1e-12
EVENT_GUARD: float = 1e-9


def guard(value: float, atol: float = TIME_ATOL, rtol: float = REL_TOL) -> float:
    """Return the guard band ``atol + rtol * |value|`` for a comparison against ``value``."""
    return atol + rtol * abs(value)
