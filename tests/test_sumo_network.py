"""SUMO integration: the shipped network, its paths, conflict zones and the mode calibration.

Zones are cross-checked against an independent brute force: two rotated rectangles (SUMO's
bounding boxes) at random front positions along both paths, tested for overlap by the separating
axis theorem; every overlapping pair must lie inside the zone box.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("sumolib", extra="sumo")

from hmhs.errors import ModelError  # noqa: E402
from hmhs.integrations.sumo import calibration as cal  # noqa: E402
from hmhs.integrations.sumo.network import ROUTE_FILE, conflict_zone, load_paths  # noqa: E402

SEED = 20261216


def _rects(path, s, length, width):
    """SUMO-style bounding boxes, shape (n, 4, 2): front at s, back at s - length, width across."""
    front, back = path.points(s), path.points(np.asarray(s) - length)
    d = front - back
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], axis=-1)[:, None, :] * width / 2
    f, b = front[:, None, :], back[:, None, :]
    return np.concatenate([f + n, f - n, b - n, b + n], axis=1)


def _overlap(a, b):
    """Separating-axis test of convex quadrilaterals a[i], b[i] (vectorised over i)."""
    out = np.ones(a.shape[0], dtype=bool)
    for poly in (a, b):
        for i in range(4):
            e = poly[:, (i + 1) % 4] - poly[:, i]
            axis = np.stack([-e[:, 1], e[:, 0]], axis=-1)[:, None, :]
            pa, pb = (a * axis).sum(-1), (b * axis).sum(-1)
            out &= ~((pa.max(1) < pb.min(1)) | (pb.max(1) < pa.min(1)))
    return out


def test_paths_follow_the_routes_through_internal_lanes():
    paths = load_paths()
    ego = paths["ego"]
    assert ego.lanes[0] == "SC_0" and ego.lanes[-1] == "CN_0" and ego.lanes[1].startswith(":C_")
    assert len(paths["left_ns"].lanes) == 4  # the left turn passes SUMO's internal junction
    assert ego.junction == pytest.approx((192.8, 207.2))
    # the ego's front bumper at the junction entry is at (1.6, -7.2) in SUMO's coordinates
    np.testing.assert_allclose(ego.points(192.8), [1.6, -7.2], atol=1e-9)
    assert ego.position("CN_0", 3.0) == pytest.approx(210.2)


@pytest.mark.parametrize("foe", ["cross_we", "cross_ew", "left_ns"])
def test_zone_contains_every_overlap_found_by_rectangles(foe):
    paths = load_paths()
    z = conflict_zone(paths["ego"], paths[foe], (5.0, 1.8), (5.0, 1.8))
    assert z is not None
    rng = np.random.default_rng(SEED)
    print("seed", SEED)
    n = 200_000
    s0, s1 = rng.uniform(185.0, 222.0, n), rng.uniform(185.0, 222.0, n)
    hit = _overlap(_rects(paths["ego"], s0, 5.0, 1.8), _rects(paths[foe], s1, 5.0, 1.8))
    assert hit.sum() > 1000  # the check is not vacuous
    inside = (z.ego[0] <= s0) & (s0 <= z.ego[1]) & (z.agent[0] <= s1) & (s1 <= z.agent[1])
    assert np.all(inside[hit]), (s0[hit & ~inside][:3], s1[hit & ~inside][:3], z)
    # and not much larger: the zone ends lie within 2 m of the extreme overlapping positions
    # (the round caps and the chord margin of the left turn cost up to ~1.5 m)
    for lo_hi, s in ((z.ego, s0), (z.agent, s1)):
        lo, hi = s[hit].min(), s[hit].max()
        assert lo - lo_hi[0] < 2.0 and lo_hi[1] - hi < 2.0, (lo_hi, lo, hi)


def test_calibration_bands_from_vtype_parameters():
    types = cal.read_vtypes(ROUTE_FILE)
    c = cal.calibrate([types[k] for k in cal.FOE_TYPES], 13.89)
    # max accel 2.6, max sigma*accel 0.5*2.6, max decel 4.5, max speedFactor 1.1, max emergency 9
    assert c.band("go") == pytest.approx((-1.3, 2.6))
    assert c.band("yield") == pytest.approx((-4.5, -0.6))
    assert c.d_bar == pytest.approx(1.95)
    assert c.vmax == pytest.approx(13.89 * 1.1) and c.vmin == 0.0
    assert c.envelope == (-9.0, 2.6)
    with pytest.raises(ModelError, match="decel"):
        cal.calibrate([cal.VehicleType(**{**types["calm_yield"].__dict__, "decel": 1.0})], 13.89)
    with pytest.raises(ModelError, match="speedDev"):
        cal.calibrate([cal.VehicleType(**{**types["calm_yield"].__dict__, "speedDev": 0.1})], 13.89)
