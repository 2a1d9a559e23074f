"""Responsibility-Sensitive Safety (RSS) as a baseline supervisor (``pip install 'hmhs[rss]'``);
see docs/rss.md.

:class:`RssSupervisor` computes RSS's proper response with the ``ad_rss`` library for the
constellations a scene's geometry gives (:mod:`.supervisor`) and clips the desired input to
its longitudinal acceleration restriction; :func:`scene_dynamics` maps every RSS parameter to
the bounds hmhs's own supervisor uses.
"""

from hmhs.integrations.rss.supervisor import (
    PRIORITIES,
    ConstellationState,
    RssBounds,
    RssRestriction,
    RssSupervisor,
    RssWorld,
    ad_rss,
    scene_decider,
    scene_dynamics,
)

__all__ = [
    "PRIORITIES",
    "ConstellationState",
    "RssBounds",
    "RssRestriction",
    "RssSupervisor",
    "RssWorld",
    "ad_rss",
    "scene_decider",
    "scene_dynamics",
]
