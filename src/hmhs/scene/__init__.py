"""The scene: one model object for one controlled vehicle and N >= 1 hidden-mode agents.

A :class:`Scene` holds every number of the model once (one ``dt``, one detection window) and
derives everything else from it, once, lazily (cached on the frozen instance): per-agent hidden
mode systems and estimators (validated against Def. 10), acceleration bounds of ``Reach(q̂)``
(Lemma 1), the supervisor (:class:`hmhs.supervisor.plans.PlanSupervisor`), capture sets per
joint estimate, an online controller for external simulators and the closed loop for
:func:`hmhs.simulate.simulate_scene`. Construction only validates (cheap: integrations rebuild
scenes as vehicles come and go); ``dataclasses.replace(scene, dt=0.5)`` builds a new, validated
scene whose detection rules, supervisor and capture sets all use the new ``dt``.

State vector ``x = (p0, v0, p1, v1, ..., pN, vN)``: the controlled vehicle first, then the agents in
order. Joint estimate: a tuple of per-agent frozensets of mode names (the product estimator,
docs/scene.md: it satisfies Def. 10 when each factor does).

Examples
--------
>>> from hmhs.kinematics import LongitudinalDynamics
>>> from hmhs.scene import Agent, ConflictZone, Mode, Scene
>>> car = LongitudinalDynamics(vmin=2.0, vmax=30.0)
>>> human = Agent("west", car, modes=(Mode("go", 0.5), Mode("stop", -0.5)), d_bar=0.3,
...               zones=(ConflictZone(ego=(100.0, 110.0), agent=(50.0, 60.0)),))
>>> scene = Scene(ego=car, u_bounds=(-1.0, 1.0), agents=(human,), dt=0.1)
>>> [sorted(q) for q in scene.initial_estimate]     # sorted: a frozenset's repr order varies
[['go', 'stop']]
>>> bool(scene.capture_set(scene.initial_estimate).contains([0.0, 10.0, 0.0, 10.0]))
False
"""

from __future__ import annotations

from hmhs.scene.loop import ControllerStep, SceneController, SceneLoop
from hmhs.scene.model import Scene
from hmhs.scene.parts import (
    Agent,
    ConflictZone,
    DetectionSpec,
    EstimatorSpec,
    JointEstimate,
    Mode,
    MovingAverageDetection,
)

__all__ = [
    "Agent",
    "ConflictZone",
    "ControllerStep",
    "DetectionSpec",
    "EstimatorSpec",
    "JointEstimate",
    "Mode",
    "MovingAverageDetection",
    "Scene",
    "SceneController",
    "SceneLoop",
]
