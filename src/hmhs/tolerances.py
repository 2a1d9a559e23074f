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

Where each band is used (every use derives from the constants above; no module has its own
epsilon):

- Capture sets (``hmhs.pre.order``): a state is in ``Pre_L ∩ Pre_H`` when the occupancy windows
  overlap within ``guard(t)``; states on the boundary, on the faces and corners of the conflict
  box are captured (closed sets). Speeds beyond ``[vmin, vmax]`` by at most the speed slack
  ``POSITION_ATOL + REL_TOL * vmax`` are rounding and are clipped onto the bound; farther out
  they raise ``StateError``.
- Supervisor (``hmhs.supervisor.order``): a plan is admissible only if it clears the capture-set
  test by ``2 * guard(t)``, so the post-step state, recomputed with other rounding, is still
  outside Ĉ. Consequence (measured in ``tests/test_edge_cases.py``): a state outside Ĉ by less
  than about one more band (e.g. one ulp of p1 outside) has no admissible input; the
  supervisor then applies eq. (4)'s fallback (the constant input of the larger separation),
  which keeps the state outside Ĉ and the run collision-free.
- Collisions in simulation (``hmhs.simulate``): windows within ``guard(dt)`` of touching are
  reported as a collision (never missed); positions are prefiltered with ``POSITION_ATOL``.
  Drivers' inputs and disturbances beyond their boxes by a position-sized band are clipped,
  farther out they are errors.
- Time grids: a switch or a scheduled input change at time t takes effect at the first sample
  ``k dt >= t`` (within ``guard``); ``T`` is a multiple of ``dt`` when :func:`steps_of` says so.
- Detection rules: the event threshold band is ``guard(vmax / T, atol=EVENT_GUARD)``, the size
  of the rounding of ``(v2(t) − v2(t − T)) / T``.
"""

from __future__ import annotations

import math

TIME_ATOL: float = 1e-9
POSITION_ATOL: float = 1e-9
REL_TOL: float = 1e-12
EVENT_GUARD: float = 1e-9


def guard(value: float, atol: float = TIME_ATOL, rtol: float = REL_TOL) -> float:
    """Return the guard band ``atol + rtol * |value|`` for a comparison against ``value``."""
    return atol + rtol * abs(value)


def steps_of(value: float, step: float) -> int | None:
    """``n`` if ``value = n * step`` for an integer ``n >= 1`` within ``guard(value)``, else None.

    Used for "T is a multiple of dt" (the moving-average window, Sec. VIII) so that a window
    written as ``0.3`` with ``dt = 0.1`` (``0.30000000000000004 / 0.1`` in floating point) is
    accepted while ``0.15`` is not. Non-finite or nonpositive arguments give None.
    """
    if not (math.isfinite(value) and math.isfinite(step) and value > 0 and step > 0):
        return None
    ratio = value / step
    if not math.isfinite(ratio):
        return None
    n = round(ratio)
    if n < 1 or abs(n * step - value) > guard(value):
        return None
    return int(n)
