"""docs/tutorial-own-model.md runs as written (issue 14), and its figure is drawn."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

DOC = Path(__file__).resolve().parents[1] / "docs" / "tutorial-own-model.md"


def test_tutorial_runs(tmp_path):
    text = DOC.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    first = blocks[0].strip().splitlines()
    assert len(first) <= 40, "the tutorial promises a model in about 30 lines"
    env: dict = {}
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), env)  # noqa: S102 - the tutorial is our own file
    fig = env["fig"]
    fig.savefig(tmp_path / "tutorial.png", dpi=80)
    assert (tmp_path / "tutorial.png").stat().st_size > 10_000
    assert not env["result"].entered_unsafe
