"""The variants figure of ``hmhs shield evaluate`` shows every interval: rates of a few per cent
get an axis zoomed to them, larger ones the whole [0, 1]."""

from __future__ import annotations

import pytest

from hmhs.app import shield


def _metrics(arrival: float, crash: float, n: int = 1000) -> dict:
    row = {"episodes": n, "arrival_rate": arrival, "crash_rate": crash,
           "arrival_rate_ci95": [arrival * 0.7, arrival * 1.35],
           "crash_rate_ci95": [crash * 0.6, crash * 1.6]}
    m = {f"{p}/{v}": dict(row) for p in shield.POLICIES for v in ("worst-case", "estimator", "oracle")}
    m["spec"] = {"env_id": "intersection-v2", "seed": 1}
    return m


@pytest.mark.parametrize(("arrival", "crash", "arrival_hi", "crash_hi"), [
    (0.039, 0.011, 1.15 * 0.039 * 1.35, 0.05),  # small rates: zoomed (a floor of 0.05)
    (0.587, 0.011, 1.02, 0.05),                  # an unshielded arrival rate: the whole axis
])
def test_axis_fits_the_intervals(tmp_path, monkeypatch, arrival, crash, arrival_hi, crash_hi):
    figs = []
    monkeypatch.setattr(shield, "save_figure", lambda fig, out, dpi: figs.append(fig) or out)
    shield.variants_figure(_metrics(arrival, crash), tmp_path / "v.png")
    (ax_a, ax_c) = figs[0].axes
    assert ax_a.get_xlim()[1] == pytest.approx(arrival_hi)
    assert ax_c.get_xlim()[1] == pytest.approx(crash_hi)
    assert ax_a.get_xlim()[0] < 0 and ax_c.get_xlim()[0] < 0  # a rate of 0 stays visible
