"""docs/tutorial-own-model.md runs as written (issue 14), and its figure is drawn."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import numpy as np

from hmhs.pre.grid import target_cells
from tests.wall_model import AB, B, WallParams, exact_wall, iou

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


def test_tutorial_default_grid_settings_are_sound_and_tight():
    # the tutorial gives no hold argument: the default (hold_horizon="auto") must give sets that
    # contain the analytic stopping-distance sets (tests/wall_model.py, the same model) and are
    # tight at the nodes
    env: dict = {}
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)[0]
    code = code.split("supervisor = ")[0]  # the model, the settings and Alg. 1
    exec(compile(code, str(DOC), "exec"), env)  # noqa: S102 - the tutorial is our own file
    pre, capture, system = env["pre"], env["capture"], env["system"]
    assert "hold_horizon" not in code and pre.settings.hold_horizon > 0
    targets = {B: system.unsafe, AB: system.unsafe | capture[B]}
    for q in (AB, B):
        exact = exact_wall(WallParams(), pre.settings.grid, q)
        nodes = pre.node_level(q, targets[q], cells=capture[q]).mask
        assert not np.any(exact & ~capture[q].mask) and not np.any(exact & ~nodes)
        assert iou(exact, nodes) >= 0.9
        band = pre.conservatism(q, targets[q], capture[q])
        own = capture[q].mask & ~target_cells(targets[q], pre.settings.grid, pre.settings.state_bounds)
        assert band["freed"] == np.count_nonzero(own & ~nodes) and band["captured"] == own.sum()
        assert 0 < band["band"] <= band["captured"]
