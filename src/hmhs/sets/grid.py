"""Sets of grid nodes: the ``Grid`` and ``GridSet`` (exact over the nodes)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hmhs.errors import SetError, StateError, field_error
from hmhs.sets.base import (
    Set,
    as_points,
    check_dim,
    point_at,
    readonly,
    step_out,
)

# ----------------------------------------------------------------------------------------------
# grids
# ----------------------------------------------------------------------------------------------


class Grid:
    """Regular grid of nodes on the box ``[lower, upper]``, both ends included on every axis.

    Frozen (immutable, hashable, ``==`` by values). Node ``i`` of axis ``a`` is
    ``axes[a][i] = linspace(lower[a], upper[a], shape[a])[i]``.

    Parameters
    ----------
    lower, upper : array_like, shape (dim,)
        Finite bounds with ``lower < upper``.
    shape : sequence of int
        Number of nodes per axis, each ``>= 2``.
    """

    __slots__ = ("_axes", "_lower", "_nodes", "_shape", "_spacing", "_upper")

    def __init__(self, lower: Any, upper: Any, shape: Sequence[int] | int) -> None:
        lo = np.atleast_1d(np.asarray(lower, dtype=float))
        hi = np.atleast_1d(np.asarray(upper, dtype=float))
        shp = np.atleast_1d(np.asarray(shape))
        if lo.ndim != 1 or lo.size == 0:
            raise field_error(SetError, "lower", "must be a non-empty 1-D array", lo.shape)
        if hi.shape != lo.shape:
            raise field_error(SetError, "upper", f"must have the shape of lower {lo.shape}", hi.shape)
        if shp.shape != lo.shape:
            raise field_error(SetError, "shape", f"must have one entry per axis ({lo.size})", shp.shape)
        for i, n in enumerate(shp.tolist()):
            if isinstance(n, bool) or not isinstance(n, int) or n < 2:
                raise field_error(SetError, f"shape[{i}]", "must be an integer >= 2", n)
        for name, arr in (("lower", lo), ("upper", hi)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise field_error(SetError, f"{name}[{bad[0]}]", "must be finite", float(arr[bad[0]]))
        bad = np.flatnonzero(~(lo < hi))
        if bad.size:
            i = int(bad[0])
            raise field_error(
                SetError, f"lower[{i}]", f"must be < upper[{i}] = {float(hi[i])!r}", float(lo[i])
            )
        object.__setattr__(self, "_lower", readonly(lo))
        object.__setattr__(self, "_upper", readonly(hi))
        object.__setattr__(self, "_shape", tuple(int(n) for n in shp.tolist()))
        object.__setattr__(self, "_spacing", readonly((hi - lo) / (shp.astype(float) - 1.0)))
        axes = tuple(readonly(np.linspace(lo[a], hi[a], self._shape[a])) for a in range(lo.size))
        object.__setattr__(self, "_axes", axes)
        object.__setattr__(self, "_nodes", None)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Grid is frozen")

    @property
    def dim(self) -> int:
        return len(self._shape)

    @property
    def lower(self) -> np.ndarray:
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        return self._upper

    @property
    def shape(self) -> tuple[int, ...]:
        return self._shape

    @property
    def spacing(self) -> np.ndarray:
        """Node spacing per axis, ``(upper - lower) / (shape - 1)``, shape ``(dim,)``."""
        return self._spacing

    @property
    def axes(self) -> tuple[np.ndarray, ...]:
        """Node coordinates per axis (read-only 1-D arrays)."""
        return self._axes

    @property
    def size(self) -> int:
        """Total number of nodes."""
        return int(np.prod(self._shape))

    def nodes(self) -> np.ndarray:
        """All node coordinates, shape ``(*shape, dim)`` (read-only, computed once)."""
        if self._nodes is None:
            nodes = np.stack(np.meshgrid(*self._axes, indexing="ij"), axis=-1)
            object.__setattr__(self, "_nodes", readonly(nodes))
        return self._nodes

    def nearest_index(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest node and whether each point lies in ``[lower, upper]``.

        Returns ``(index, inside)``: ``index`` int array ``(..., dim)`` clipped into the grid
        (ties half-way between two nodes go to the upper node), ``inside`` bool ``(...)``
        (closed box test).
        """
        p = as_points(points, self.dim)
        t = (p - self._lower) / self._spacing
        idx = np.floor(t + 0.5).astype(np.int64)
        idx = np.clip(idx, 0, np.asarray(self._shape) - 1)
        inside = np.asarray(np.all((p >= self._lower) & (p <= self._upper), axis=-1))
        return idx, inside

    def flat_index(self, index: Any) -> np.ndarray:
        """Row-major flat index of node indices ``index`` (int array ``(..., dim)``)."""
        idx = np.asarray(index)
        if idx.ndim == 0 or idx.shape[-1] != self.dim or not np.issubdtype(idx.dtype, np.integer):
            raise field_error(
                StateError, "index", f"must be an int array of shape (..., {self.dim})", idx.shape
            )
        if np.any(idx < 0) or np.any(idx >= np.asarray(self._shape)):
            raise field_error(StateError, "index", f"must lie in [0, shape) = {self._shape}")
        return np.asarray(np.ravel_multi_index(tuple(np.moveaxis(idx, -1, 0)), self._shape))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Grid):
            return NotImplemented
        return (
            self._shape == other._shape
            and np.array_equal(self._lower, other._lower)
            and np.array_equal(self._upper, other._upper)
        )

    def __hash__(self) -> int:
        return hash((self._shape, self._lower.tobytes(), self._upper.tobytes()))

    def __repr__(self) -> str:
        return f"Grid(lower={self._lower.tolist()}, upper={self._upper.tolist()}, shape={self._shape})"


class GridSet(Set):
    """A set of grid nodes, read as a subset of ``R^dim`` by nearest-node lookup.

    A point is in the set when it lies in the grid box ``[lower, upper]`` and its nearest node
    (``Grid.nearest_index``) is marked in ``mask``; points outside the box are members iff
    ``outside`` is True. The grid predecessor operator (``hmhs.pre.grid``) produces these for
    the capture-set iteration of Alg. 1; union, intersection, equality and inclusion with a
    ``GridSet`` on the same grid are exact (mask-wise, plus the ``outside`` flag).

    Parameters
    ----------
    grid : Grid
    mask : bool array of shape ``grid.shape``
    outside : bool
        Membership of points outside the grid box.
    """

    __slots__ = ("_grid", "_mask", "_outside")

    def __init__(self, grid: Grid, mask: Any, outside: bool = False) -> None:
        if not isinstance(grid, Grid):
            raise field_error(SetError, "grid", "must be an hmhs.sets.Grid", type(grid).__name__)
        m = np.asarray(mask)
        if m.dtype != np.bool_:
            raise field_error(SetError, "mask", "must be a bool array", str(m.dtype))
        if m.shape != grid.shape:
            raise field_error(SetError, "mask", f"must have shape grid.shape {grid.shape}", m.shape)
        if not isinstance(outside, bool | np.bool_):
            raise field_error(SetError, "outside", "must be a bool", outside)
        self._grid = grid
        self._mask = readonly(m)
        self._outside = bool(outside)

    @classmethod
    def from_set(cls, grid: Grid, s: Set, outside: bool = False) -> GridSet:
        """Sample ``s`` at the grid nodes: ``mask = s.contains(grid.nodes())``."""
        if not isinstance(s, Set):
            raise field_error(SetError, "set", "must be an hmhs.sets.Set", type(s).__name__)
        if s.dim != grid.dim:
            raise field_error(SetError, "set.dim", f"must equal grid.dim {grid.dim}", s.dim)
        return cls(grid, np.asarray(s.contains(grid.nodes()), dtype=bool), outside)

    @property
    def dim(self) -> int:
        return self._grid.dim

    @property
    def grid(self) -> Grid:
        return self._grid

    @property
    def mask(self) -> np.ndarray:
        """Member nodes, bool array of ``grid.shape`` (read-only)."""
        return self._mask

    @property
    def outside(self) -> bool:
        return self._outside

    def contains(self, points: Any) -> np.ndarray:
        idx, inside = self._grid.nearest_index(points)
        hit = self._mask[tuple(np.moveaxis(idx, -1, 0))]
        return np.asarray(np.where(inside, hit, self._outside))

    def _same_grid(self, other: GridSet, op: str) -> None:
        if other._grid != self._grid:
            raise field_error(
                SetError, "other.grid", f"must equal self.grid {self._grid!r} for {op}", other._grid
            )

    def union(self, other: Set) -> Set:
        other = check_dim(self, other, "union")
        if isinstance(other, GridSet):
            self._same_grid(other, "union")
            return GridSet(self._grid, self._mask | other._mask, self._outside or other._outside)
        return super().union(other)

    def intersection(self, other: Set) -> Set:
        other = check_dim(self, other, "intersection")
        if isinstance(other, GridSet):
            self._same_grid(other, "intersection")
            return GridSet(self._grid, self._mask & other._mask, self._outside and other._outside)
        return super().intersection(other)

    def complement(self) -> GridSet:
        """``R^dim`` minus this set (exact under the nearest-node reading)."""
        return GridSet(self._grid, ~self._mask, not self._outside)

    def is_empty(self) -> bool:
        return not self._outside and not bool(self._mask.any())

    def _outside_point(self) -> np.ndarray:
        p = np.array(self._grid.lower, dtype=float)
        below = step_out(float(p[0]), -1.0)
        if below is None:  # lower[0] is -max float: step out above instead
            below = step_out(float(self._grid.upper[0]), 1.0)
        p[0] = below
        return p

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        if not isinstance(other, GridSet):
            return None
        self._same_grid(other, "is_subset")
        extra = self._mask & ~other._mask
        hits = np.argwhere(extra)
        if hits.shape[0]:
            return False, point_at(self._grid.axes, hits[0])
        if self._outside and not other._outside:
            return False, self._outside_point()
        return True, None

    def count(self) -> int:
        """Number of member nodes."""
        return int(self._mask.sum())

    def fraction(self) -> float:
        """Fraction of grid nodes that are members."""
        return self.count() / self._grid.size

    def iou(self, other: GridSet) -> float:
        """Intersection over union of the node masks (1.0 when both are empty)."""
        if not isinstance(other, GridSet):
            raise field_error(SetError, "other", "must be a GridSet for iou", type(other).__name__)
        self._same_grid(other, "iou")
        union = int(np.count_nonzero(self._mask | other._mask))
        if union == 0:
            return 1.0
        return int(np.count_nonzero(self._mask & other._mask)) / union

    def nodes_in(self) -> np.ndarray:
        """Coordinates of the member nodes, shape ``(count, dim)``."""
        return self._grid.nodes()[self._mask]

    def __repr__(self) -> str:
        out = ", outside=True" if self._outside else ""
        return f"GridSet({self._grid!r}, count={self.count()}/{self._grid.size}{out})"
