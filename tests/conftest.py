"""Shared test configuration: hypothesis profiles and fixed seeds."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# CI: derandomized (reproducible), no deadline (a 2-core CI box is slow and noisy).
settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    max_examples=60,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, max_examples=60)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))
