"""``hmhs report DIR``: a self-contained page per result folder, rendered in real headless Chromium.

The folders are produced by the real commands (reduced sizes, seeds fixed: run seed 0, campaign
seed 7, falsification seed 3). Chromium (Debian's ``chromium``) is an optional engine: the
rendering test skips without it on a developer's machine and fails in CI (tests/conftest.py).
"""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from hmhs.app import report as page
from hmhs.cli import app
from tests.conftest import require_program

PROVENANCE_MARK = "report-test-provenance-7c1f"


def _invoke(args: list[str]) -> None:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, (args, res.output)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    run, camp, fals = base / "run", base / "campaign", base / "falsify"
    _invoke(["run", "intersection", "--out", str(run), "--duration", "25"])
    _invoke(["evaluate", "intersection", "--episodes", "40", "--chunk-size", "20", "--duration", "15",
             "--seed", "7", "--no-progress", "--out", str(camp)])
    _invoke(["falsify", "intersection", "--supervisor", "estimator", "--corners", "8", "--sobol", "8",
             "--de-popsize", "2", "--de-maxiter", "1", "--horizon", "15", "--seed", "3", "--out", str(fals)])
    # provenance.json is written by the commands where the campaign store does so; make sure one
    # folder holds one with a marker so the page is seen to show it
    prov = camp / "provenance.json"
    data = json.loads(prov.read_text()) if prov.exists() else {}
    data["test_marker"] = PROVENANCE_MARK
    prov.write_text(json.dumps(data))
    return {"run": run, "campaign": camp, "falsify": fals}


@pytest.mark.parametrize("kind", ["run", "campaign", "falsify"])
def test_page_is_self_contained_and_complete(folders, kind):
    folder = folders[kind]
    res = CliRunner().invoke(app, ["report", str(folder)])
    assert res.exit_code == 0, res.output
    html = (folder / "report.html").read_text(encoding="utf-8")
    pngs = sorted(folder.glob("*.png"))
    assert pngs and html.count('src="data:image/png;base64,') == len(pngs)
    # nothing fetched from anywhere: every src/href is inline data or a fragment
    for ref in re.findall(r'(?:src|href)="([^"]*)"', html):
        assert ref.startswith(("data:", "#")), ref
    assert "<script" not in html
    if kind == "run":
        s = json.loads((folder / "summary.json").read_text())
        assert "Run summary" in html and f'<td class="num">{s["overrides"]}</td>' in html
        assert f"{s['overrides']} overrides, minimum separation" in html
        assert "Run parameters" in html and "d_bar" in html
    elif kind == "campaign":
        assert "Campaign: supervisors on the same episodes" in html and "Ordering checks" in html
        assert "set-membership" in html and "Model parameters" in html
        assert PROVENANCE_MARK in html
    else:
        assert "Falsification (seed 3)" in html and "negative" in html
        assert "No provenance.json" in html or "Provenance" in html


def test_bad_folder_and_unwritable_out_exit_2_before_writing(folders, tmp_path):
    res = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "DIR: must be an existing folder" in res.output
    res = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert res.exit_code == 2 and "holds none of" in res.output
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = CliRunner().invoke(app, ["report", str(folders["run"]), "--out", str(blocker / "r.html")])
    assert res.exit_code == 2 and res.output.startswith("error: --out:") and res.output.count("\n") == 1
    (folders["run"] / "bad").mkdir(exist_ok=True)
    (folders["run"] / "bad" / "summary.json").write_text("{not json")
    res = CliRunner().invoke(app, ["report", str(folders["run"] / "bad")])
    assert res.exit_code == 2 and "summary.json is not valid JSON" in res.output
    assert not (folders["run"] / "bad" / "report.html").exists()


def test_page_renders_in_headless_chromium(folders, tmp_path):
    """Loads without console errors, exceptions or failed loads; every figure decodes; the
    screenshot is not blank and shows the figures' colours (matplotlib's tab10 palette)."""
    from matplotlib.image import imread

    from tests.chromium import load_page

    chromium = require_program("chromium", "apt-get install -y chromium")
    folder = folders["campaign"]
    for p in folders["falsify"].glob("*.png"):  # one page with every kind of figure
        (folder / p.name).write_bytes(p.read_bytes())
    out = page.write_report(folder)
    shot_path = tmp_path / "report.png"
    load = load_page(chromium, out)
    shot_path.write_bytes(load.screenshot)
    print(f"screenshot: {shot_path}")
    assert load.errors == [], load.errors
    assert load.title.startswith("hmhs report")
    assert len(load.images) == len(list(folder.glob("*.png"))) >= 4
    assert all(i["complete"] and i["naturalWidth"] > 300 for i in load.images), load.images
    img = imread(io.BytesIO(load.screenshot))[..., :3]
    assert img.shape[0] > 2000 and img.shape[1] >= 1000  # the whole page, not the viewport
    assert float(img.std()) > 0.05  # not blank
    rgb = np.round(img * 255).astype(int).reshape(-1, 3)
    for colour in ((255, 127, 14), (31, 119, 180), (44, 160, 44)):  # tab:orange, blue, green
        near = np.all(np.abs(rgb - colour) <= 12, axis=1)
        assert near.sum() > 500, colour  # filled bars of the figures, not text
