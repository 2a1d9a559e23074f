"""The paper's intersection (Sec. IV-B, VIII, Fig. 3) as a :class:`hmhs.scene.Scene` with N = 1.

Every number comes from :class:`hmhs.examples.intersection.IntersectionParams` (the paper's
values and the documented defaults, validated there): vehicle 1 is the controlled vehicle (eq. (1)),
vehicle 2 the agent ``"vehicle2"`` with modes a, c, b (β_a, β_c, β_b), the mode chain
a -> c -> b (event σ), the estimator of Sec. VIII (q̂1 = {a,b,c}, q̂2 = {b,c}, q̂3 = {b}) and the
moving-average events y_cb (threshold 0) and y_b (threshold −d̄) over the window T. The scene's
family is ``"constant"`` (Prop. 15): its capture sets and supervisor decisions are those of
``hmhs.pre.order`` / ``hmhs.supervisor.order`` (tests/test_scene.py checks them on random states).
"""

from __future__ import annotations

from hmhs.examples.intersection import paper_intersection

__all__ = ["paper_intersection"]
