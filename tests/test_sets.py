"""Tests of hmhs.sets: the Set interface, Box, Grid, GridSet and the lazy combinations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hmhs.errors import SetError, StateError
from hmhs.sets import (
    Box,
    BoxUnion,
    Grid,
    GridSet,
    IntersectionSet,
    Set,
    UnionSet,
    interval_union,
)

# ----------------------------------------------------------------------------------------------
# contains: shapes and validation
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "s",
    [
        Box([0.0, 0.0], [1.0, 2.0]),
        GridSet.from_set(Grid([0, 0], [1, 2], [5, 9]), Box([0.0, 0.0], [1.0, 2.0])),
        UnionSet(Box([0.0, 0.0], [1.0, 1.0]), Box([0.0, 1.0], [1.0, 2.0])),
        IntersectionSet(Box([0.0, 0.0], [1.0, 2.0]), Box([-5.0, -5.0], [5.0, 5.0])),
    ],
    ids=["box", "gridset", "union", "intersection"],
)
def test_contains_shapes(s: Set) -> None:
    one = s.contains([0.5, 1.0])
    assert isinstance(one, np.ndarray) and one.shape == () and one.dtype == bool and bool(one)
    assert not bool(s.contains([3.0, 1.0]))
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.0, 3.0, size=(7, 2))
    res = s.contains(pts)
    assert res.shape == (7,) and res.dtype == bool
    expected = (pts[:, 0] >= 0) & (pts[:, 0] <= 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= 2)
    if not isinstance(s, GridSet):  # grid sets quantise to nodes; checked separately
        np.testing.assert_array_equal(res, expected)
    pts3 = rng.uniform(-1.0, 3.0, size=(3, 4, 2))
    res3 = s.contains(pts3)
    assert res3.shape == (3, 4)
    np.testing.assert_array_equal(res3.reshape(-1), s.contains(pts3.reshape(-1, 2)))


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0], np.zeros((4, 3)), 1.0])
def test_contains_wrong_last_dim_names_points(bad: object) -> None:
    with pytest.raises(StateError, match=r"points: must have shape \(\.\.\., 2\)"):
        Box([0, 0], [1, 1]).contains(bad)


def test_contains_refuses_non_numeric() -> None:
    with pytest.raises(StateError, match=r"points: must be a numeric array of shape \(\.\.\., 2\)"):
        Box([0, 0], [1, 1]).contains([["a", "b"]])


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_contains_refuses_non_finite(value: float) -> None:
    with pytest.raises(StateError, match=r"points: must be finite"):
        Box([-np.inf, 0], [np.inf, 1]).contains([[0.0, 0.5], [value, 0.5]])


def test_one_d_set_needs_trailing_axis() -> None:
    b = Box([0.0], [1.0])
    np.testing.assert_array_equal(b.contains([[0.5], [2.0]]), [True, False])
    assert bool(b.contains([1.0]))
    with pytest.raises(StateError, match="points"):
        b.contains([0.5, 2.0])  # 2 scalars are not 2 points of dimension 1: ambiguous, refused


# ----------------------------------------------------------------------------------------------
# Box
# ----------------------------------------------------------------------------------------------


def test_box_is_closed_and_allows_infinite_bounds() -> None:
    b = Box([0.0, -np.inf], [1.0, 2.0])
    corners = np.array([[0.0, 2.0], [1.0, 2.0], [1.0, -1e300], [0.0, -5.0]])
    assert b.contains(corners).all()
    just_out = np.array(
        [
            [np.nextafter(0.0, -1.0), 0.0],
            [np.nextafter(1.0, 2.0), 0.0],
            [0.5, np.nextafter(2.0, 3.0)],
        ]
    )
    assert not b.contains(just_out).any()
    assert b.volume() == np.inf
    assert Box([0, 0], [2, 3]).volume() == 6.0
    assert Box([0, 0], [0, 3]).volume() == 0.0
    assert bool(Box([1.0, 1.0], [1.0, 1.0]).contains([1.0, 1.0]))  # a degenerate box is a point


def test_box_validation_messages() -> None:
    with pytest.raises(SetError, match=r"lower\[1\]: must be <= upper\[1\] = 0\.0 \(got 1\.0\)"):
        Box([0.0, 1.0], [1.0, 0.0])
    with pytest.raises(SetError, match=r"upper\[0\]: must not be NaN"):
        Box([0.0], [np.nan])
    with pytest.raises(SetError, match=r"upper: must have the shape of lower"):
        Box([0.0, 0.0], [1.0])
    with pytest.raises(SetError, match=r"lower: must be a non-empty 1-D array"):
        Box([], [])


def test_box_bounds_are_read_only_copies() -> None:
    lo = np.array([0.0, 0.0])
    b = Box(lo, [1.0, 1.0])
    lo[0] = 5.0
    assert b.lower[0] == 0.0
    with pytest.raises(ValueError):
        b.lower[0] = 3.0


def test_box_intersection_is_box() -> None:
    a = Box([0.0, 0.0], [2.0, 2.0])
    b = Box([1.0, -1.0], [3.0, 1.5])
    c = a & b
    assert isinstance(c, Box)
    np.testing.assert_array_equal(c.lower, [1.0, 0.0])
    np.testing.assert_array_equal(c.upper, [2.0, 1.5])
    touching = a & Box([2.0, 2.0], [4.0, 4.0])  # closed boxes sharing a corner meet in a point
    assert isinstance(touching, Box) and not touching.is_empty() and touching.volume() == 0.0
    disjoint = a & Box([2.5, 0.0], [3.0, 1.0])
    assert isinstance(disjoint, Box) and disjoint.is_empty()
    assert not disjoint.contains(np.array([[2.7, 0.5], [1.0, 1.0]])).any()
    assert (Box.empty(2) & a).is_empty()


def test_box_subset_and_witness() -> None:
    a = Box([0.0, 0.0], [1.0, 1.0])
    big = Box([-1.0, -np.inf], [1.0, np.inf])
    assert a.is_subset(big) and not big.is_subset(a)
    ok, w = big.is_subset(a, witness=True)
    assert not ok and w is not None and np.all(np.isfinite(w))
    assert bool(big.contains(w)) and not bool(a.contains(w))
    assert a.is_subset(a, witness=True) == (True, None)
    assert Box.empty(2).is_subset(a) and not a.is_subset(Box.empty(2))
    assert a == Box([0, 0], [1, 1]) and a != Box([0, 0], [1, 1.5])
    assert Box.empty(2) == Box.empty(2)
    assert Box.empty(2) == (a & Box([3, 3], [4, 4]))


def test_dimension_mismatch_is_set_error() -> None:
    a, b = Box([0.0], [1.0]), Box([0.0, 0.0], [1.0, 1.0])
    for op in (a.union, a.intersection, a.is_subset, a.equals):
        with pytest.raises(SetError, match=r"other\.dim: must equal 1"):
            op(b)
    with pytest.raises(SetError, match=r"sets\[1\]\.dim"):
        UnionSet(a, b)


def test_sets_are_unhashable() -> None:
    with pytest.raises(TypeError):
        hash(Box([0.0], [1.0]))


# ----------------------------------------------------------------------------------------------
# Grid
# ----------------------------------------------------------------------------------------------


def test_grid_nodes_axes_spacing() -> None:
    g = Grid([0.0, -1.0], [1.0, 1.0], [3, 5])
    assert g.dim == 2 and g.size == 15 and g.shape == (3, 5)
    np.testing.assert_allclose(g.spacing, [0.5, 0.5])
    np.testing.assert_array_equal(g.axes[0], [0.0, 0.5, 1.0])
    nodes = g.nodes()
    assert nodes.shape == (3, 5, 2)
    np.testing.assert_array_equal(nodes[2, 4], [1.0, 1.0])  # both ends included
    np.testing.assert_array_equal(nodes[1, 0], [0.5, -1.0])
    idx, inside = g.nearest_index(nodes)
    np.testing.assert_array_equal(idx, np.stack(np.indices((3, 5)), axis=-1))
    assert inside.all()
    np.testing.assert_array_equal(g.flat_index(idx).reshape(-1), np.arange(15))


def test_grid_nearest_index_clips_and_flags_outside() -> None:
    g = Grid([0.0], [1.0], [11])
    idx, inside = g.nearest_index([[0.04], [0.06], [1.0], [1.3], [-0.2], [0.97]])
    np.testing.assert_array_equal(idx[:, 0], [0, 1, 10, 10, 0, 10])
    np.testing.assert_array_equal(inside, [True, True, True, False, False, True])
    exact = Grid([0.0], [1.0], [5])  # spacing 0.25: the ties below are exact in binary
    np.testing.assert_array_equal(exact.nearest_index([[0.125], [0.375]])[0][:, 0], [1, 2])
    one_idx, one_inside = g.nearest_index([0.5])
    assert one_idx.shape == (1,) and one_inside.shape == () and int(one_idx[0]) == 5


def test_grid_frozen_and_equality_by_value() -> None:
    g = Grid([0, 0], [1, 1], (4, 4))
    assert g == Grid(np.zeros(2), np.ones(2), [4, 4])
    assert hash(g) == hash(Grid(np.zeros(2), np.ones(2), [4, 4]))
    assert g != Grid([0, 0], [1, 1], (4, 5)) and g != Grid([0, 0], [1, 2], (4, 4))
    with pytest.raises(AttributeError):
        g.shape = (2, 2)  # type: ignore[misc]
    with pytest.raises(ValueError):
        g.lower[0] = 1.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (([0, 0], [1, 1], [4, 1]), r"shape\[1\]: must be an integer >= 2 \(got 1\)"),
        (([0, 0], [1, 1], [4.5, 3]), r"shape\[0\]: must be an integer >= 2"),
        (([0, 0], [1, np.inf], [4, 4]), r"upper\[1\]: must be finite"),
        (([0, 2], [1, 1], [4, 4]), r"lower\[1\]: must be < upper\[1\] = 1\.0 \(got 2\.0\)"),
        (([0, 1], [1, 1], [4, 4]), r"lower\[1\]: must be < upper\[1\]"),
        (([0, 0], [1, 1], [4]), r"shape: must have one entry per axis"),
    ],
)
def test_grid_validation_messages(args: tuple, message: str) -> None:
    with pytest.raises(SetError, match=message):
        Grid(*args)


# ----------------------------------------------------------------------------------------------
# GridSet
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def grid() -> Grid:
    return Grid([0.0, 0.0], [1.0, 1.0], [11, 11])


def test_gridset_nearest_node_semantics(grid: Grid) -> None:
    mask = np.zeros(grid.shape, dtype=bool)
    mask[3, 7] = True
    s = GridSet(grid, mask)
    # every point whose nearest node is (0.3, 0.7) is in, its neighbours' points are not
    pts = np.array([[0.3, 0.7], [0.26, 0.74], [0.34, 0.66], [0.24, 0.7], [0.3, 0.76], [0.36, 0.7]])
    np.testing.assert_array_equal(s.contains(pts), [True, True, True, False, False, False])
    assert s.count() == 1 and s.fraction() == 1 / 121
    np.testing.assert_allclose(s.nodes_in(), [[0.3, 0.7]])


def test_gridset_outside_flag(grid: Grid) -> None:
    full = np.ones(grid.shape, dtype=bool)
    pts = np.array([[0.5, 0.5], [1.0, 1.0], [1.01, 0.5], [-0.01, 0.5]])
    np.testing.assert_array_equal(GridSet(grid, full).contains(pts), [True, True, False, False])
    np.testing.assert_array_equal(
        GridSet(grid, ~full, outside=True).contains(pts), [False, False, True, True]
    )
    assert GridSet(grid, ~full).is_empty() and not GridSet(grid, ~full, outside=True).is_empty()


def test_gridset_from_set_samples_nodes(grid: Grid) -> None:
    box = Box([0.2, 0.0], [0.5, 0.35])
    s = GridSet.from_set(grid, box)
    # nodes x in {0.2, ..., 0.5} (4 values) and y in {0.0, ..., 0.3} (4 values)
    assert s.count() == 16
    assert box.contains(s.nodes_in()).all()
    np.testing.assert_array_equal(s.mask, box.contains(grid.nodes()))
    with pytest.raises(SetError, match=r"set\.dim: must equal grid\.dim 2"):
        GridSet.from_set(grid, Box([0.0], [1.0]))


def test_gridset_algebra(grid: Grid) -> None:
    a = GridSet.from_set(grid, Box([0.0, 0.0], [0.5, 0.5]))
    b = GridSet.from_set(grid, Box([0.3, 0.3], [1.0, 1.0]))
    u, i = a | b, a & b
    assert isinstance(u, GridSet) and isinstance(i, GridSet)
    np.testing.assert_array_equal(u.mask, a.mask | b.mask)
    np.testing.assert_array_equal(i.mask, a.mask & b.mask)
    assert i.count() == 9 and a.count() == 36 and b.count() == 64
    assert a.iou(b) == pytest.approx(9 / (36 + 64 - 9))
    assert a.iou(a) == 1.0
    empty = GridSet(grid, np.zeros(grid.shape, dtype=bool))
    assert empty.iou(empty) == 1.0 and a.iou(empty) == 0.0
    assert i.is_subset(a) and i.is_subset(b) and a.is_subset(u) and not u.is_subset(a)
    ok, w = u.is_subset(a, witness=True)
    assert not ok and bool(u.contains(w)) and not bool(a.contains(w))
    assert a == GridSet(grid, a.mask.copy()) and a != b
    c = a.complement()
    assert (a & c).is_empty() and (a | c).complement().is_empty()
    assert c.count() == 121 - 36 and c.outside


def test_gridset_outside_in_subset_witness(grid: Grid) -> None:
    m = np.zeros(grid.shape, dtype=bool)
    a, b = GridSet(grid, m, outside=True), GridSet(grid, m)
    ok, w = a.is_subset(b, witness=True)
    assert not ok and bool(a.contains(w)) and not bool(b.contains(w))
    assert b.is_subset(a) and a != b


def test_gridset_mixed_types_are_lazy(grid: Grid) -> None:
    a = GridSet.from_set(grid, Box([0.0, 0.0], [0.5, 0.5]))
    box = Box([0.4, 0.4], [2.0, 2.0])
    u, i = a | box, a & box
    assert isinstance(u, UnionSet) and isinstance(i, IntersectionSet)
    pts = np.array([[0.1, 0.1], [1.5, 1.5], [0.45, 0.45], [3.0, 3.0]])
    np.testing.assert_array_equal(u.contains(pts), a.contains(pts) | box.contains(pts))
    np.testing.assert_array_equal(i.contains(pts), [False, False, True, False])
    with pytest.raises(SetError, match=r"IntersectionSet: emptiness cannot be decided.*Box, GridSet"):
        i.is_empty()
    with pytest.raises(SetError, match="Box, GridSet"):
        u.equals(a)
    with pytest.raises(SetError, match=r"inclusion GridSet ⊆ Box cannot be decided"):
        a.is_subset(box)


def test_gridset_errors(grid: Grid) -> None:
    other = Grid([0.0, 0.0], [1.0, 1.0], [21, 21])
    a = GridSet(grid, np.zeros(grid.shape, dtype=bool))
    b = GridSet(other, np.zeros(other.shape, dtype=bool))
    for op in (a.union, a.intersection, a.is_subset, a.iou):
        with pytest.raises(SetError, match=r"other\.grid: must equal self\.grid"):
            op(b)
    with pytest.raises(SetError, match=r"mask: must have shape grid\.shape \(11, 11\)"):
        GridSet(grid, np.zeros((11, 10), dtype=bool))
    with pytest.raises(SetError, match=r"mask: must be a bool array"):
        GridSet(grid, np.zeros(grid.shape))


# ----------------------------------------------------------------------------------------------
# lazy sets
# ----------------------------------------------------------------------------------------------


def test_lazy_sets_fold_when_members_share_an_exact_type(grid: Grid) -> None:
    a = GridSet.from_set(grid, Box([0.0, 0.0], [0.5, 0.5]))
    b = GridSet.from_set(grid, Box([0.3, 0.3], [1.0, 1.0]))
    lazy_u, lazy_i = UnionSet(a, b), IntersectionSet(a, b)
    assert lazy_u.equals(a | b) and lazy_i.equals(a & b)
    assert not lazy_i.is_empty() and lazy_i.is_subset(a)
    ok, w = lazy_u.is_subset(a, witness=True)
    assert not ok and bool(b.contains(w)) and not bool(a.contains(w))
    assert a.is_subset(lazy_u) and not lazy_u.is_subset(lazy_i)


def test_lazy_union_emptiness_and_memberwise_subset() -> None:
    g = Grid([0.0, 0.0], [1.0, 1.0], [5, 5])
    empty_grid = GridSet(g, np.zeros(g.shape, dtype=bool))
    u = UnionSet(Box.empty(2), empty_grid)
    assert u.is_empty()  # a union is empty iff every member is (exact member-wise)
    assert not UnionSet(Box([0, 0], [1, 1]), empty_grid).is_empty()
    nested = UnionSet(UnionSet(Box([0, 0], [1, 1]), empty_grid), Box([2, 2], [3, 3]))
    assert len(nested.sets) == 3  # flattened
    big = IntersectionSet(Box([-1, -1], [4, 4]), Box([-2, -2], [5, 5]))
    assert Box([0, 0], [1, 1]).is_subset(big)
    with pytest.raises(SetError, match="UnionSet: inclusion cannot be decided"):
        nested.is_subset(Box([-1, -1], [5, 5]))  # empty_grid ⊆ Box is not decidable exactly


def test_lazy_set_validation() -> None:
    with pytest.raises(SetError, match="sets: must contain at least one Set"):
        UnionSet()
    with pytest.raises(SetError, match=r"sets\[0\]: must be an hmhs\.sets\.Set"):
        IntersectionSet([0.0, 1.0])  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# BoxUnion: examples
# ----------------------------------------------------------------------------------------------


def test_touching_intervals_merge() -> None:
    a = interval_union((0, 1), (1, 2))
    assert a == interval_union((0, 2)) and a.intervals() == [(0.0, 2.0)]
    assert repr(a) == "interval_union((0.0, 2.0))"
    gap = interval_union((2, 3), (0, 1), (0.5, 0.75))
    assert gap.intervals() == [(0.0, 1.0), (2.0, 3.0)]
    ok, w = interval_union((0, 3)).is_subset(gap, witness=True)
    assert not ok and 1.0 < float(w[0]) < 2.0
    assert gap != interval_union((0, 3))


def test_box_union_of_boxes_and_mixed_algebra() -> None:
    a, b = Box([0.0, 0.0], [1.0, 1.0]), Box([1.0, 0.0], [2.0, 1.0])
    u = a | b
    assert isinstance(u, BoxUnion) and u == Box([0.0, 0.0], [2.0, 1.0])
    assert len(u) == 1  # side-by-side boxes merge into one
    i = Box([0.5, 0.5], [1.5, 3.0]) & u
    assert isinstance(i, BoxUnion) and i == Box([0.5, 0.5], [1.5, 1.0])
    l_shape = Box([0, 0], [2, 1]) | Box([0, 0], [1, 2])
    assert len(l_shape) == 2 and not l_shape.equals(Box([0, 0], [2, 2]))
    ok, w = Box([0, 0], [2, 2]).is_subset(l_shape, witness=True)
    assert not ok and bool(Box([0, 0], [2, 2]).contains(w)) and not bool(l_shape.contains(w))
    assert (l_shape & Box([1.5, 1.5], [3, 3])).is_empty()
    assert UnionSet(a, b).equals(u)  # a lazy union of boxes folds into a BoxUnion
    grid = Grid([0, 0], [2, 2], [5, 5])
    assert isinstance(u | GridSet.from_set(grid, a), UnionSet)
    assert isinstance(u & GridSet.from_set(grid, a), IntersectionSet)


def test_box_union_infinite_bounds_and_float_edges() -> None:
    neg = interval_union((-np.inf, 0.0))
    assert neg.is_subset(interval_union((-np.inf, 1.0)))
    ok, w = interval_union((-np.inf, 1.0)).is_subset(neg, witness=True)
    assert not ok and 0.0 < float(w[0]) <= 1.0
    line = interval_union((-np.inf, np.inf))
    assert not interval_union((-1e308, 1e308)).equals(line)
    ok, w = line.is_subset(interval_union((-1e308, 1e308)), witness=True)
    assert not ok and np.isfinite(w).all() and abs(float(w[0])) > 1e308
    big = np.finfo(float).max
    # the same finite float points (module docstring): no finite float lies beyond max float
    assert interval_union((-big, big)) == line
    a = 0.5
    b = float(np.nextafter(a, 1.0))
    assert interval_union((0.0, a), (b, 1.0)) == interval_union((0.0, 1.0))  # no float between
    half_plane = BoxUnion([Box([0.0, -np.inf], [np.inf, np.inf])])
    assert Box([1.0, -5.0], [2.0, 5.0]).is_subset(half_plane)
    assert not half_plane.is_subset(Box([0.0, -1e9], [1e9, 1e9]))


def test_box_union_validation() -> None:
    with pytest.raises(SetError, match=r"intervals\[1\]: must have lo <= hi"):
        interval_union((0, 1), (3, 2))
    with pytest.raises(SetError, match=r"intervals\[0\]: must be a \(lo, hi\) pair"):
        interval_union((0, 1, 2))  # type: ignore[arg-type]
    with pytest.raises(SetError, match=r"dim: must be given when boxes is empty"):
        BoxUnion([])
    with pytest.raises(SetError, match=r"boxes\[1\]\.dim: must equal dim 1"):
        BoxUnion([Box([0], [1]), Box([0, 0], [1, 1])])
    with pytest.raises(SetError, match=r"boxes\[0\]: must be a Box or BoxUnion"):
        BoxUnion([GridSet(Grid([0], [1], [3]), np.ones(3, dtype=bool))], 1)  # type: ignore[list-item]
    with pytest.raises(SetError, match=r"dim: must be 1 for intervals\(\)"):
        BoxUnion([Box([0, 0], [1, 1])]).intervals()


# ----------------------------------------------------------------------------------------------
# BoxUnion: properties (hypothesis), checked against dense point membership
# ----------------------------------------------------------------------------------------------

# Integer bounds in [-3, 3] (or ±inf): every atom of the cell decomposition contains a point of
# the dense probe lattice of step 1/4 on [-4.5, 4.5] (bounds, gap midpoints, both outer rays),
# so agreement on the lattice is an independent, exact check of equality and inclusion.
_BOUND = st.integers(-3, 3).map(float)
_PROBE_1D = np.arange(-4.5, 4.5 + 0.125, 0.25)[:, None]
_PROBE_2D = np.stack(np.meshgrid(_PROBE_1D[:, 0], _PROBE_1D[:, 0], indexing="ij"), axis=-1)


@st.composite
def _interval(draw: st.DrawFn) -> tuple[float, float]:
    lo, hi = sorted((draw(_BOUND), draw(_BOUND)))
    if draw(st.integers(0, 7)) == 0:
        lo = -np.inf
    if draw(st.integers(0, 7)) == 0:
        hi = np.inf
    return lo, hi


@st.composite
def _boxes(draw: st.DrawFn, dim: int) -> list[Box]:
    boxes = []
    for _ in range(draw(st.integers(0, 4))):
        bounds = [draw(_interval()) for _ in range(dim)]
        boxes.append(Box([b[0] for b in bounds], [b[1] for b in bounds]))
    return boxes


def _box_union(dim: int) -> st.SearchStrategy[BoxUnion]:
    return _boxes(dim).map(lambda boxes: BoxUnion(boxes, dim))


def _dense(s: Set) -> np.ndarray:
    return s.contains(_PROBE_1D if s.dim == 1 else _PROBE_2D)


_triples = st.integers(1, 2).flatmap(lambda d: st.tuples(_box_union(d), _box_union(d), _box_union(d)))


@given(_triples)
def test_union_intersection_commutative_associative(abc: tuple[BoxUnion, ...]) -> None:
    a, b, c = abc
    assert (a | b).equals(b | a)
    assert (a & b).equals(b & a)
    assert ((a | b) | c).equals(a | (b | c))
    assert ((a & b) & c).equals(a & (b & c))
    assert (a & (b | c)).equals((a & b) | (a & c))  # distributive law
    np.testing.assert_array_equal(_dense(a | b), _dense(a) | _dense(b))
    np.testing.assert_array_equal(_dense(a & b), _dense(a) & _dense(b))


@given(_triples)
def test_subset_laws_and_witness(abc: tuple[BoxUnion, ...]) -> None:
    a, b, _ = abc
    assert a.is_subset(a | b) and (a & b).is_subset(a)
    ok, w = a.is_subset(b, witness=True)
    dense_ok = not np.any(_dense(a) & ~_dense(b))
    assert ok == dense_ok
    if ok:
        assert w is None
    else:
        assert w.shape == (a.dim,) and np.isfinite(w).all()
        assert bool(a.contains(w)) and not bool(b.contains(w))


@given(_triples)
def test_equality_agrees_with_dense_membership(abc: tuple[BoxUnion, ...]) -> None:
    a, b, _ = abc
    assert a.equals(b) == bool(np.array_equal(_dense(a), _dense(b)))
    assert a.is_empty() == (not _dense(a).any())


@given(st.integers(1, 2).flatmap(lambda d: st.tuples(st.just(d), _boxes(d))))
def test_construction_keeps_the_set(dim_boxes: tuple[int, list[Box]]) -> None:
    dim, boxes = dim_boxes
    u = BoxUnion(boxes, dim)
    expected = np.zeros(_dense(u).shape, dtype=bool)
    for b in boxes:
        expected |= _dense(b)
    np.testing.assert_array_equal(_dense(u), expected)  # simplification/merging is exact
    assert len(u) <= len(boxes)


@given(st.lists(_interval(), max_size=6))
def test_intervals_sorted_disjoint_and_faithful(ivs: list[tuple[float, float]]) -> None:
    u = interval_union(*ivs)
    merged = u.intervals()
    for (lo0, hi0), (lo1, hi1) in zip(merged, merged[1:], strict=False):
        assert lo0 <= hi0 < lo1 <= hi1  # strictly separated: touching intervals were merged
    expected = np.zeros(_PROBE_1D.shape[0], dtype=bool)
    for lo, hi in ivs:
        expected |= (_PROBE_1D[:, 0] >= lo) & (_PROBE_1D[:, 0] <= hi)
    np.testing.assert_array_equal(u.contains(_PROBE_1D), expected)
    assert interval_union(*merged) == u
