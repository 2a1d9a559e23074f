"""Run the ``Examples`` sections (doctests) of the package's docstrings.

Every module of ``hmhs`` whose source holds a ``>>>`` prompt is collected (new examples run
without registering them here); the main public API must have examples (``DOCUMENTED``).
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

import hmhs
from tests.conftest import require_extra

ROOT = Path(hmhs.__file__).parent

#: Modules of the main public API that must carry runnable examples.
DOCUMENTED = (
    "hmhs.model", "hmhs.estimator", "hmhs.sets", "hmhs.capture", "hmhs.examples.intersection",
    "hmhs.campaign.stats", "hmhs.scene",
)


#: What each optional engine's examples import (the extras of pyproject.toml).
ENGINE_MODULES: dict[str, tuple[str, ...]] = {
    "sumo": ("libsumo", "sumolib"),
    "gymnasium": ("gymnasium", "highway_env"),
    "rss": ("ad_rss",),
    "commonroad": ("commonroad",),
}


def _modules_with_examples() -> list[str]:
    names = []
    for info in pkgutil.walk_packages([str(ROOT)], prefix="hmhs."):
        rel = Path(*info.name.split(".")[1:])
        path = ROOT / rel / "__init__.py" if info.ispkg else ROOT / rel.with_suffix(".py")
        if path.is_file() and ">>> " in path.read_text(encoding="utf-8"):
            names.append(info.name)
    return sorted(names)


MODULES = _modules_with_examples()


def test_every_engine_with_examples_names_its_modules():
    engines = {m.split(".")[2] for m in MODULES if m.startswith("hmhs.integrations.")}
    assert engines <= set(ENGINE_MODULES), f"add {engines - set(ENGINE_MODULES)} to ENGINE_MODULES"


def test_main_api_has_examples():
    missing = [m for m in DOCUMENTED if m not in MODULES]
    assert not missing, f"no Examples section in {missing}"


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    if name.startswith("hmhs.integrations."):  # optional engines: skip locally, fail in CI
        # the engine's own modules, not the hmhs module (which imports them lazily, so it imports
        # without them while its examples cannot run)
        engine = name.split(".")[2]
        extra = {"gymnasium": "gym"}.get(engine, engine)
        for dep in ENGINE_MODULES.get(engine, ()):
            require_extra(dep, extra=extra)
        require_extra(name, extra=extra)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                             raise_on_error=False, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
    assert result.attempted > 0
