"""Figures (hmhs.plot): they return Figures, write nothing, and draw what the legend says."""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.errors import ConfigError
from hmhs.examples import intersection as ix
from hmhs.plot import Lane, RoadMap, episode_view, plot_snapshots, plot_timeline, plot_topdown
from hmhs.simulate import simulate


@pytest.fixture(scope="module")
def run():
    return simulate(ix.closed_loop(), ix.default_scenario(20.0, 0))


def test_lane_pose_follows_arc_length():
    lane = Lane.turn("left", (0.0, -20.0), 90.0, 100.0, before=20.0, radius=10.0, angle_deg=90.0,
                     after=30.0)
    xy, h = lane.pose(np.array([100.0, 120.0]))
    assert np.allclose(xy, [[0.0, -20.0], [0.0, 0.0]])
    assert np.isclose(h[0], np.pi / 2)
    quarter = 0.5 * np.pi * 10.0
    xy, h = lane.pose(120.0 + quarter)
    assert np.allclose(xy, [-10.0, 10.0], atol=0.05) and np.isclose(h, np.pi, atol=0.05)


def test_timeline_lists_every_agent_and_units(run):
    fig = plot_timeline(run, title="t")
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "input u (m/s²)" in labels
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any(t.startswith("q̂: {a,b,c} → {b,c} at") for t in texts), texts
    legend = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    assert "inside its conflict interval" in legend


def test_snapshots_legend_in_plain_words(run):
    fig = plot_snapshots(run, ix.closed_loop().capture, instants=[0, 50], grid=41)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(t.startswith("Pre_H boundary: inside, even full throttle") for t in legend)
    assert any(t.startswith("Pre_L boundary: inside, even full braking") for t in legend)
    assert "(p1, p2) so far" in legend


def test_topdown_draws_one_rectangle_per_vehicle_in_the_window(run):
    view = episode_view(run)
    k = int(np.argmax(view.ego_position >= 480.0))  # vehicle 1 near the junction
    fig = plot_topdown(run, ix.roadmap(), instants=[0, k])
    ax0, ax1 = fig.axes[:2]
    # t = 0: both vehicles are more than 100 m away: arrows with distances, no rectangle
    assert sum(1 for p in ax0.patches if p.get_facecolor()[:3] == (0.12156862745098039, 0.4666666666666667,
                                                                    0.7058823529411765)) == 0
    assert any(t.get_text().endswith(" m\naway") for t in ax0.texts)
    vehicles = [p for p in ax1.patches if p.get_zorder() == 3]
    assert len(vehicles) >= 1
    with pytest.raises(ConfigError, match="roadmap.lanes"):
        plot_topdown(run, RoadMap(ix.roadmap().lanes[:1], 3.5, (-1, 1, -1, 1)))
