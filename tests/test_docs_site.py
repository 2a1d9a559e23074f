"""The documentation site builds in strict mode (broken references, missing modules, docstring
sections griffe cannot parse all fail); skipped without the ``docs`` extra, required in CI."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from tests.conftest import require_extra

ROOT = Path(__file__).resolve().parents[1]


def test_mkdocs_build_strict(tmp_path):
    require_extra("mkdocs", extra="docs")
    require_extra("mkdocstrings_handlers.python", extra="docs")
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    index = re.sub(r"<[^>]+>", "", (tmp_path / "site" / "index.html").read_text(encoding="utf-8"))
    assert "pip install -e . &amp;&amp; hmhs run intersection" in index  # the README is the home page
    api = (tmp_path / "site" / "api" / "core.html").read_text(encoding="utf-8")
    assert "HiddenModeSystem" in api and "Estimator" in api
