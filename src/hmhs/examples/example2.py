"""A concrete instance of the paper's Example 2: two estimator modes in a loop, ``q̂2 ⊆ q̂1``.

The system lives on the line, ``X = R``, with two hidden modes and a loop ``a ⇄ b`` (events
``sigma_ab``, ``sigma_ba``), so ``Reach({a}) = {a, b}``:

- mode ``a``: ``ẋ = u + d``, ``d ∈ [−0.1, 0.1]`` (the controller dominates);
- mode ``b``: ``ẋ = 0.2·u + d``, ``d ∈ [0.15, 0.3]`` (a drift to the right the controller cannot
  cancel);

``u ∈ [−0.5, 0.5]``, ``Bad = [0, 1] ∪ [3, 4]``. The estimator has ``q̂1 = {a, b}`` and
``q̂2 = {a}`` with ``R̂(q̂1, y*) = q̂2`` and ``R̂(q̂2, y*) = q̂1`` (one kernel set, ``q̂2 ⊆ q̂1``, so
Thm. 3 applies). With the exact interval Pre (:mod:`hmhs.pre.interval`),
``Pre(q̂2, Bad) = Bad`` and ``Pre(q̂1, Bad) = (−∞, 4]``, and Alg. 1 stops after three steps at
``S = (Pre(q̂1, Bad), Pre(q̂1, Bad))``, as the paper argues.
"""

from __future__ import annotations

import numpy as np

from hmhs.capture import CaptureResult, capture_sets, describe_estimate
from hmhs.estimator import Estimator
from hmhs.model import HiddenModeSystem
from hmhs.pre.interval import IntervalMode, IntervalPre
from hmhs.sets import Box, BoxUnion, interval_union

MODES = {"a": IntervalMode(1.0, -0.1, 0.1), "b": IntervalMode(0.2, 0.15, 0.3)}
U_LOW, U_HIGH = -0.5, 0.5
Q1 = frozenset({"a", "b"})
Q2 = frozenset({"a"})


def unsafe() -> BoxUnion:
    """``Bad = [0, 1] ∪ [3, 4]``."""
    return interval_union((0.0, 1.0), (3.0, 4.0))


def system() -> HiddenModeSystem:
    """The hidden mode system ``H`` of this instance."""

    def field(mode: IntervalMode):
        return lambda x, u, d: mode.gain * np.asarray(u)[..., :1] + np.asarray(d)[..., :1]

    return HiddenModeSystem(
        modes=["a", "b"],
        events=["sigma_ab", "sigma_ba"],
        transitions={("a", "sigma_ab"): "b", ("b", "sigma_ba"): "a"},
        dynamics={name: field(m) for name, m in MODES.items()},
        state_dim=1,
        control_set=Box([U_LOW], [U_HIGH]),
        disturbance_set={name: Box([m.d_low], [m.d_high]) for name, m in MODES.items()},
        unsafe=unsafe(),
        state_names=["x"],
    )


def estimator() -> Estimator:
    """Example 2's estimator: ``q̂1 = {a, b}`` ⇄ ``q̂2 = {a}`` on the event ``y*``."""
    return Estimator(
        modes=[Q1, Q2],
        events=["y*"],
        transitions={(Q1, "y*"): Q2, (Q2, "y*"): Q1},
        initial=Q1,
        system=system(),
    )


def pre() -> IntervalPre:
    """The exact Pre of this instance."""
    return IntervalPre(MODES, U_LOW, U_HIGH)


def analyze(method: str = "fixed_point") -> CaptureResult:
    """Run Alg. 1 (or another method of :func:`hmhs.capture.capture_sets`) on the instance."""
    return capture_sets(estimator(), unsafe(), pre(), method=method)


def _fmt_set(s) -> str:
    parts = []
    for lo, hi in s.intervals():
        parts.append(f"[{lo:g}, {hi:g}]".replace("[-inf", "(-inf").replace("inf]", "inf)"))
    return " ∪ ".join(parts) if parts else "∅"


def trace_dict(result: CaptureResult) -> dict:
    """Alg. 1's trace as plain data (for ``--json``)."""
    return {
        "instance": "example2",
        "method": result.method,
        "iterations": result.iterations,
        "terminates_by_theorem3": result.termination.terminates if result.termination else None,
        "steps": [
            {
                "k": step.iteration,
                "sets": {describe_estimate(q): _fmt_set(s) for q, s in step.sets.items()},
                "changed": sorted(describe_estimate(q) for q in step.changed),
            }
            for step in result.trace
        ],
        "capture_sets": {describe_estimate(q): _fmt_set(s) for q, s in result.items()},
    }
