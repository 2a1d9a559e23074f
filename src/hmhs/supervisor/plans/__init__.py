"""Sampled-time supervisor for one controlled vehicle and N hidden-mode agents (plan families).

Generalises :mod:`hmhs.supervisor.order` (eq. (3)-(4), Thm. 2, Prop. 15) from one conflict to
``Z >= 1`` conflict zones with ``N >= 1`` uncontrolled agents; the argument is in
``docs/scene.md`` (design note §2-§4).

Windows (Lemma 1 bands)
-----------------------
Zone ``z`` is ``Z0_z × Z_z`` (an interval on the ego path times one on its agent's path). From the
agent's state and the acceleration bounds ``[a_low, a_high]`` of ``Reach(q̂_i)`` the agent can be
inside ``Z_z`` only during ``[t_in, t_out]`` (:func:`hmhs.kinematics.band_window`: entry under the
top, exit under the bottom, saturation included). The window does not depend on the ego input.

Plans and admissibility
-----------------------
A *plan* is an open-loop ego input signal from now on. Plan ``π`` is *feasible* if for every active
zone the ego's occupancy ``[e_in, e_out]`` of ``Z0_z`` under ``π`` (exact closed-form times,
:func:`plan_time`, never sub-sampled) is disjoint from the agent's window, in one of two ways:
AFTER (``e_in > t_out + m·guard``, or the ego never enters) or BEFORE (``t_in > e_out + m·guard``).
A zone is inactive when its agent can no longer enter it (``t_in = inf``: past it, or stopping
before it) or the ego is past it. An input ``u`` is *admissible* iff "``u`` for one step ``dt``,
then a plan of the family ``F``" is feasible (``m = 2``). The capture set of a joint estimate is the
set of states from which no plan of ``F`` is feasible (``m = 1``, one guard band less than the
supervisor, as in :mod:`hmhs.supervisor.order`).

Families (both closed under tails: the tail after one step of a plan of ``F`` is in ``F``):

* ``"constant"``: ``{u_L forever, u_H forever}`` (Prop. 15). For one zone this is exactly
  :class:`~hmhs.supervisor.order.OrderSupervisor` and ``Pre_L ∩ Pre_H`` (by order preservation
  only "u then u_L: AFTER" and "u then u_H: BEFORE" can hold first, so only those are evaluated).
* ``"switch-once"``: ``u_H`` for ``s`` steps then ``u_L`` forever, ``u_L`` for ``s`` steps then
  ``u_H`` forever, ``s = 0..S`` (``S`` = horizon in steps), plus both constants. Within one of the
  two sub-families the plans are ordered by aggressiveness, so every AFTER constraint holds on a
  down-set of ``s`` and every BEFORE constraint on an up-set (order preservation); the feasible
  ``s`` are found by bisection per zone (``O(Z log S)`` closed-form times) and the candidate is
  then re-checked directly on every zone (soundness never rests on the monotonicity of rounded
  numbers).

Guarantee (docs/scene.md): if the per-agent estimates are correct (Def. 10 (i)), every agent's
acceleration stays in the bounds of its estimate's ``Reach`` and estimates only move inside
``Reach`` (Def. 10 (ii)), then from a state outside the capture set an admissible input exists at
every step and no collision with any agent happens, at or between the samples (recursive
feasibility: each agent's window after a step lies inside its old window shifted by ``dt``, and
the tail of the chosen plan is in ``F``).

Decision: ``u_d`` passes iff admissible; otherwise the nearest admissible input, verified
admissible. For one active zone the admissible set is ``[u_L, u*] ∪ [u**, u_H]`` (for each plan,
AFTER holds on a down-set of the first input and BEFORE on an up-set, and ``u_L``/``u_H`` start
every plan's tail), so bisection from each bound gives ``u*`` and ``u**`` (ties braking). For
several active zones the admissible set is a union of intervals with gaps; a scan outward from
``u_d`` on both sides at once (step ``(u_H - u_L)/SCAN``) brackets the first admissible point
and bisection refines it: any admissible input nearer by more than one step lies in an island
narrower than one step (tests/test_plans_nearest.py). The scan runs only when a bound is
admissible, as along every in-model run from outside the capture set (recursive feasibility).
No admissible bound (the state is in the capture set or, in a few states no in-model run
reaches, admissible inputs exist only strictly inside the bounds): eq. (4) fallback, ``u_L`` if
"brake and let every agent pass" has the larger time separation than
"accelerate and clear every zone first", else ``u_H``.

Robust use (measurement errors): the kernels take the ego state used for the BEFORE constraints
and the one used for the AFTER constraints separately, and the agent windows per zone computed by
the caller (:meth:`PlanSupervisor.decide_windows`); every constraint is monotone in those states
(order preservation), so evaluating each at its worst corner is the robust test. With equal ego
states and the windows of :meth:`PlanSupervisor.windows` it is the plain test.
"""

from __future__ import annotations

from hmhs.supervisor.plans.core import (
    FAMILIES,
    KERNELS,
    PlanCaptureSet,
    PlanDecision,
    PlanSupervisor,
    Zone,
    decide_kernel,
    margin_kernel,
    validate_kernel,
    windows_kernel,
)
from hmhs.supervisor.plans.reference import plan_time

__all__ = [
    "FAMILIES",
    "KERNELS",
    "PlanCaptureSet",
    "PlanDecision",
    "PlanSupervisor",
    "Zone",
    "decide_kernel",
    "margin_kernel",
    "plan_time",
    "validate_kernel",
    "windows_kernel",
]
