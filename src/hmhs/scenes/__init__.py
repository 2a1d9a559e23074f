"""Random scenes (leaf package): library constructors of :class:`hmhs.scene.Scene`.

- :func:`random_scene`: random scenes with N agents (tests, benchmarks); :func:`chain_agent`,
  :func:`conflict_states` (random states with real conflicts).

(The paper's intersection as a scene is ``hmhs.examples.paper_scene.paper_intersection``: its
numbers live in the example's ``IntersectionParams``, and library modules do not import examples.)
"""

from hmhs.scenes.random import chain_agent, conflict_states, random_scene

__all__ = ["chain_agent", "conflict_states", "random_scene"]
