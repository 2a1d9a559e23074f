"""Issue 14: the wall model (two hidden modes, saturated speed, {a,b} -> {b}) on the grid Pre.

Reproduction: plain cell abstractions drift near rest and capture every node. The hold
certificate (docs/grid.md) gives sound and tight sets without hand-written safe states,
cross-checked against the analytic stopping-distance sets for several parameter sets.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmhs.capture import capture_sets
from hmhs.errors import ConfigError
from hmhs.pre.grid import GridEdgeWarning, GridPre, GridPreSettings, target_parts
from hmhs.sets import Box, GridSet
from hmhs.supervisor.grid import GridSupervisor
from tests.wall_model import (
    AB,
    INF,
    B,
    WallParams,
    drive,
    exact_wall,
    iou,
    wall_estimator,
    wall_grid,
    wall_system,
)

PARAMS = [
    WallParams(),
    WallParams(wall=20.0, vmax=8.0, u_low=-1.0, beta_a=0.3, beta_b=-0.2, d_bar=0.1),
    WallParams(wall=40.0, vmax=12.0, u_low=-3.0, u_high=2.0, beta_a=1.0, beta_b=0.0, d_bar=0.5),
]


def settings(p: WallParams, shape=(41, 15), hold=True, dt=1.0) -> GridPreSettings:
    return GridPreSettings(
        grid=wall_grid(p, shape),
        dt=dt,
        substeps=8,
        state_bounds=Box([-INF, 0.0], [INF, p.vmax]),
        hold_horizon=2.0 * p.vmax / p.decel({"a", "b"}) if hold else None,
        hold_substeps=60,
    )


def test_without_hold_the_drift_captures_every_node_and_warns():
    p = PARAMS[0]
    s = wall_system(p)
    for dt in (0.1, 2.0):
        op = GridPre(s, settings(p, (25, 9), hold=False, dt=dt))
        assert op.settings.enclosure == "monotone"  # "auto" on a cooperative f with np.where
        with pytest.warns(GridEdgeWarning, match="fills the grid"):
            res = capture_sets(wall_estimator(s), s.unsafe, op)
        assert res[AB].mask.all() and res[B].mask.all()
        assert exact_wall(p, op.settings.grid, AB).mean() < 0.7  # the true set is much smaller


def test_lipschitz_refusal_names_the_discontinuity():
    p = PARAMS[0]
    st = GridPreSettings(grid=wall_grid(p, (25, 9)), dt=2.0, enclosure="lipschitz")
    with pytest.raises(ConfigError, match="np.where"):
        GridPre(wall_system(p), st)({"b"}, wall_system(p).unsafe)


def score_wall(p: WallParams, op: GridPre, label="") -> dict:
    """Alg. 1 on the wall with ``op``, scored against the analytic sets (asserts no miss)."""
    s = op.system
    res = capture_sets(wall_estimator(s), s.unsafe, op)
    g = op.settings.grid
    targets = {B: s.unsafe, AB: s.unsafe | res[B]}
    out = {}
    for q in (AB, B):
        exact = exact_wall(p, g, q)
        cells = res[q].mask
        nodes = op.node_level(q, targets[q], cells=res[q]).mask
        out[q] = (iou(exact, cells), iou(exact, nodes))
        print(label, sorted(q), "cells IoU", out[q][0], "nodes IoU", out[q][1])
        assert not np.any(exact & ~cells), "cell set misses an analytically captured node"
        assert not np.any(exact & ~nodes), "node set misses an analytically captured node"
        assert not cells.all()
    return out


@pytest.mark.parametrize("k", range(len(PARAMS)))
def test_hold_certificate_sound_and_tight_on_the_wall(k):
    p = PARAMS[k]
    for cells, nodes in score_wall(p, GridPre(wall_system(p), settings(p)), k).values():
        assert nodes >= 0.9
        assert cells >= 0.8


@pytest.mark.parametrize(("k", "dt"), [(0, 1.0), (1, 1.0), (2, 1.0), (0, 0.5)])
def test_default_settings_sound_and_tight_on_the_wall(k, dt):
    # no hold argument: hold_horizon="auto" picks the horizon from the model (settle probe)
    p = PARAMS[k]
    st = GridPreSettings(
        grid=wall_grid(p, (41, 15)), dt=dt, substeps=8, state_bounds=Box([-INF, 0.0], [INF, p.vmax])
    )
    op = GridPre(wall_system(p), st)
    T = op.settings.hold_horizon
    # the latest settle time is the braking time from vmax at the weakest deceleration
    # (estimate {a,b}, hardest brake u_low), within the probe's resolution
    assert vmax_over_a(p) <= op.hold_choice["settle"] <= vmax_over_a(p) + 2 * op.hold_choice["cap"] / 256
    assert T == pytest.approx(1.25 * op.hold_choice["settle"])
    for cells, nodes in score_wall(p, op, (k, dt)).values():
        assert nodes >= 0.9
        assert cells >= 0.8


def test_default_horizon_is_tight_a_longer_one_certifies_nothing_more():
    # any horizon is sound; twice the default horizon (and substeps) gives the same cells, half
    # of it loses cells of the widest estimate (their braking enclosure settles too late)
    p = PARAMS[0]
    s = wall_system(p)
    bounds = Box([-INF, 0.0], [INF, p.vmax])
    st = GridPreSettings(grid=wall_grid(p, (41, 15)), dt=1.0, substeps=8, state_bounds=bounds)
    op = GridPre(s, st)
    T, S = op.settings.hold_horizon, op.settings.hold_substeps
    assert 8 <= S <= 128

    def sets(pre):
        return capture_sets(wall_estimator(s), s.unsafe, pre)

    auto = sets(op)
    longer = sets(GridPre(s, dataclasses.replace(st, hold_horizon=2 * T, hold_substeps=2 * S)))
    shorter = sets(GridPre(s, dataclasses.replace(st, hold_horizon=T / 2, hold_substeps=S // 2)))
    for q in (AB, B):
        assert np.array_equal(auto[q].mask, longer[q].mask)
        assert np.all(auto[q].mask <= shorter[q].mask)
    assert shorter[AB].count() > auto[AB].count()


def vmax_over_a(p: WallParams) -> float:
    return p.vmax / p.decel(AB)


def test_hold_none_switches_the_certificate_off_and_auto_resolves_to_none_for_lipschitz():
    p = PARAMS[0]
    off = GridPre(wall_system(p), settings(p, (25, 9), hold=False))
    assert off.settings.hold_horizon is None
    # a Lipschitz run (the certificate needs the monotone enclosure) is unchanged by "auto"
    from hmhs.examples import example3 as e3

    st = e3.grid_settings(shape=(15, 15), substeps=8, mixture=4)
    assert st.hold_horizon == "auto"
    op = GridPre(e3.system("eq5", 0.05), st)
    assert op.settings.enclosure == "lipschitz" and op.settings.hold_horizon is None
    with pytest.raises(ConfigError, match="hold_horizon"):
        GridPreSettings(grid=wall_grid(p, (25, 9)), dt=1.0, hold_horizon="soon")
    with pytest.raises(ConfigError, match="hold_substeps"):
        GridPreSettings(grid=wall_grid(p, (25, 9)), dt=1.0, hold_substeps="many")


def test_pre_is_idempotent_on_its_own_results():
    p = PARAMS[0]
    s = wall_system(p)
    op = GridPre(s, settings(p, (25, 9)))
    once = op(B, s.unsafe)
    twice = op(B, s.unsafe | once)
    assert np.array_equal(once.mask, twice.mask)
    # a foreign GridSet (no provenance) is tested along the tubes: sound, may only grow
    from hmhs.sets import GridSet

    plain = op(B, s.unsafe | GridSet(once.grid, once.mask))
    assert np.all(once.mask <= plain.mask)


def test_supervisor_on_hold_sets_passes_the_driver_with_margin_and_never_hits():
    p = PARAMS[0]
    s = wall_system(p)
    op = GridPre(s, settings(p))
    res = capture_sets(wall_estimator(s), s.unsafe, op)
    sup = GridSupervisor(op, dict(res), dt=0.2)
    rng = np.random.default_rng(14)
    print("seed 14")
    # analytic margin: stopping point at least 2 cells + the distance of one period at full
    # throttle before the wall -> the driver's input must pass
    a = p.decel(AB)
    h = op.settings.grid.spacing
    for x in rng.uniform([0.0, 0.0], [p.wall, p.vmax], size=(60, 2)):
        v1 = min(x[1] + 0.2 * (p.u_high + p.beta_a + p.d_bar), p.vmax)
        p1 = x[0] + 0.2 * v1
        if p1 + v1**2 / (2 * a) < p.wall - 2 * h[0] - v1 * h[1] / a:
            sup.reset()
            dec = sup.decide(AB, x, [p.u_high])
            assert not dec.overridden, x
    for x0 in ([0.0, 0.0], [10.0, 5.0]):
        sup.reset()
        max_p, decs = drive(sup, x0, 120, rng, p)
        assert max_p < p.wall
        assert all(d.certified for d in decs)
        assert any(d.overridden for d in decs) and not decs[0].overridden


def test_hold_certificate_from_one_state_stops_early_with_the_whole_horizon_answer():
    # one state stops once every control is decided; the same state twice (the grid-node path)
    # integrates the whole horizon: the answers must agree, certified and refused ones alike
    p = PARAMS[0]
    s = wall_system(p)
    op = GridPre(s, settings(p, (25, 9))).with_step(0.2, 4)
    g = op.settings.grid
    cells = np.zeros(g.shape, dtype=bool)
    cells[-6:, -3:] = True  # a grid part too (tested by cells)
    boxes, mask = target_parts(s.unsafe | GridSet(g, cells), g)
    assert boxes and mask is not None
    ctl = np.vstack([[p.u_high], op.controls])
    seen = set()
    for x in ([0.0, 0.0], [5.0, 9.0], [20.0, 3.0], [26.0, 8.0], [29.0, 0.5]):
        x = np.asarray(x)
        one = op.hold_certificate(AB, x[None], np.zeros(2), ctl, boxes, mask)
        two = op.hold_certificate(AB, np.stack([x, x]), np.zeros(2), ctl, boxes, mask)
        assert np.array_equal(one[0], two[0]) and np.array_equal(one[0], two[1]), x
        seen |= set(one[0].tolist())
    assert seen == {True, False}
