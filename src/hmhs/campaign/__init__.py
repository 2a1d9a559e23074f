"""Validation campaigns for the intersection supervisor: Monte Carlo, falsification, Dask.

- :mod:`hmhs.campaign.episodes`: random episodes (initial states, hidden driver, driver 1);
- :mod:`hmhs.campaign.core`: the supervisor variants compared and the per-step probe;
- :mod:`hmhs.campaign.runner`: deterministic chunks, Dask execution, metrics;
- :mod:`hmhs.campaign.falsify`: corner, Sobol and differential-evolution collision search;
- :mod:`hmhs.campaign.stats`: Clopper–Pearson and Wilson bounds, paired ordering checks;
- (the table, metrics.json and comparison figures are written by :mod:`hmhs.app.campaign_report`).

See ``docs/campaigns.md``.
"""

from hmhs.campaign.core import SUPERVISORS, SceneProbe, model_context, run_variant
from hmhs.campaign.episodes import (
    DISTURBANCE_PROFILES,
    DRIVER_POLICIES,
    EpisodeBatch,
    EpisodeDistribution,
    sample_episodes,
)
from hmhs.campaign.runner import CampaignResult, CampaignSpec, chunk_seed, execute, run_campaign, run_chunk
from hmhs.campaign.stats import clopper_pearson_interval, clopper_pearson_upper

__all__ = [
    "DISTURBANCE_PROFILES",
    "DRIVER_POLICIES",
    "SUPERVISORS",
    "CampaignResult",
    "CampaignSpec",
    "EpisodeBatch",
    "EpisodeDistribution",
    "SceneProbe",
    "chunk_seed",
    "clopper_pearson_interval",
    "clopper_pearson_upper",
    "execute",
    "model_context",
    "run_campaign",
    "run_chunk",
    "run_variant",
    "sample_episodes",
]
