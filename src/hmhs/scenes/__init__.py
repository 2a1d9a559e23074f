"""Ready scenes (leaf package): library constructors of :class:`hmhs.scene.Scene`.

(The paper's intersection as a scene is ``hmhs.examples.paper_scene.paper_intersection``: its
numbers live in the example's ``IntersectionParams``, and library modules do not import examples.)
- :func:`random_scene`: random scenes with N agents (tests, benchmarks); :func:`chain_agent`.
"""

from hmhs.scenes.random import chain_agent, random_scene

__all__ = ["chain_agent", "paper_intersection", "random_scene"]
