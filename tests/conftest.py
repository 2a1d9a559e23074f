"""Shared test configuration: hypothesis profiles, fixed seeds, optional engines.

Optional engines (SUMO, Gymnasium/highway-env, Chromium, the docs tools) are extras: on a
developer's machine their tests skip when the engine is absent; in CI (``.ci/run`` exports
``HMHS_REQUIRE_EXTRAS=1``) a missing engine is a failure, so CI cannot go green by skipping.
Use :func:`require_extra` for Python packages and :func:`require_program` for executables::

    from tests.conftest import require_extra
    libsumo = require_extra("libsumo", extra="sumo")      # module level or inside a test
"""

from __future__ import annotations

import importlib
import os
import shutil
from types import ModuleType

import pytest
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

REQUIRE_EXTRAS_ENV = "HMHS_REQUIRE_EXTRAS"


def extras_required() -> bool:
    """True when optional engines must be present (``HMHS_REQUIRE_EXTRAS=1``, set by ``.ci/run``)."""
    return os.environ.get(REQUIRE_EXTRAS_ENV, "").strip() not in ("", "0", "false", "no")


def _missing(what: str) -> None:
    if extras_required():
        pytest.fail(f"{what} ({REQUIRE_EXTRAS_ENV}=1: optional engines are required here)",
                    pytrace=False)
    pytest.skip(what, allow_module_level=True)


def require_extra(module: str, extra: str, minversion: str | None = None) -> ModuleType:
    """Import ``module`` of the optional extra ``extra``; skip if absent, fail in CI.

    Like ``pytest.importorskip``, but with ``HMHS_REQUIRE_EXTRAS=1`` a missing module (or one
    older than ``minversion``) fails the test (or the collection, at module level) instead.
    """
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        _missing(f"{module} not importable ({exc}); install it with pip install -e '.[{extra}]'")
        raise  # unreachable: _missing raises
    if minversion is not None:
        from packaging.version import Version

        have = getattr(mod, "__version__", "0")
        if Version(have) < Version(minversion):
            _missing(f"{module} {have} < {minversion}; pip install -e '.[{extra}]'")
    return mod


def require_program(name: str, hint: str) -> str:
    """Path of the executable ``name`` (``shutil.which``); skip if absent, fail in CI.

    ``hint`` says how to install it (e.g. ``"apt-get install chromium"``).
    """
    path = shutil.which(name)
    if path is None:
        _missing(f"{name} not found on PATH; install it with {hint}")
    return path  # type: ignore[return-value]
