"""Exact finite unions of closed boxes: ``Box``, ``BoxUnion`` and ``interval_union``."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from hmhs.errors import SetError, field_error
from hmhs.sets.base import (
    Set,
    as_points,
    axis_representatives,
    cell_mask,
    check_dim,
    point_at,
    readonly,
)

# ----------------------------------------------------------------------------------------------
# boxes
# ----------------------------------------------------------------------------------------------


class Box(Set):
    """Closed box ``{x : lower <= x <= upper}`` in ``R^dim``; bounds may be ``±inf``.

    Used for the control set ``U``, disturbance sets ``D`` (Def. 1) and the conflict box ``Bad``
    of the intersection example (Sec. V). ``Box.empty(dim)`` is the empty set.

    Parameters
    ----------
    lower, upper : array_like, shape (dim,)
        Bounds; NaN refused, ``lower[i] <= upper[i]`` required.

    Examples
    --------
    >>> from hmhs import Box
    >>> bad = Box([500.0, 500.0], [550.0, 550.0])              # the intersection's conflict box
    >>> bad.contains([[510.0, 549.0], [560.0, 520.0]]).tolist()
    [True, False]
    >>> bad.volume(), bad.is_subset(Box([0.0, 0.0], [1e3, 1e3]))
    (2500.0, True)
    >>> (bad & Box([540.0, 0.0], [600.0, 505.0]))
    Box(lower=[540.0, 500.0], upper=[550.0, 505.0])
    """

    __slots__ = ("_empty", "_lower", "_upper")

    def __init__(self, lower: Any, upper: Any) -> None:
        lo = np.atleast_1d(np.asarray(lower, dtype=float))
        hi = np.atleast_1d(np.asarray(upper, dtype=float))
        if lo.ndim != 1 or lo.size == 0:
            raise field_error(SetError, "lower", "must be a non-empty 1-D array", lo.shape)
        if hi.shape != lo.shape:
            raise field_error(SetError, "upper", f"must have the shape of lower {lo.shape}", hi.shape)
        for name, arr in (("lower", lo), ("upper", hi)):
            nan = np.flatnonzero(np.isnan(arr))
            if nan.size:
                raise field_error(SetError, f"{name}[{nan[0]}]", "must not be NaN", float("nan"))
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise field_error(
                SetError, f"lower[{i}]", f"must be <= upper[{i}] = {float(hi[i])!r}", float(lo[i])
            )
        self._lower = readonly(lo)
        self._upper = readonly(hi)
        self._empty = False

    @classmethod
    def empty(cls, dim: int) -> Box:
        """The empty subset of ``R^dim`` (stored with ``lower = +inf``, ``upper = -inf``)."""
        if int(dim) != dim or dim < 1:
            raise field_error(SetError, "dim", "must be an integer >= 1", dim)
        box = cls.__new__(cls)
        box._lower = readonly(np.full(int(dim), np.inf))
        box._upper = readonly(np.full(int(dim), -np.inf))
        box._empty = True
        return box

    @classmethod
    def from_bounds(cls, *bounds: tuple[float, float]) -> Box:
        """``Box.from_bounds((lo0, hi0), (lo1, hi1), ...)``: one ``(lo, hi)`` pair per axis."""
        if not bounds:
            raise field_error(SetError, "bounds", "must give at least one (lo, hi) pair")
        arr = np.asarray(bounds, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise field_error(SetError, "bounds", "must be (lo, hi) pairs", arr.shape)
        return cls(arr[:, 0], arr[:, 1])

    @property
    def dim(self) -> int:
        return int(self._lower.size)

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds (read-only; ``+inf`` for the empty box)."""
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds (read-only; ``-inf`` for the empty box)."""
        return self._upper

    def contains(self, points: Any) -> np.ndarray:
        p = as_points(points, self.dim)
        if self._empty:
            return np.zeros(p.shape[:-1], dtype=bool)
        return np.asarray(np.all((p >= self._lower) & (p <= self._upper), axis=-1))

    def is_empty(self) -> bool:
        return self._empty

    def volume(self) -> float:
        """Lebesgue measure (``inf`` for an unbounded box of positive width in every axis)."""
        if self._empty:
            return 0.0
        width = self._upper - self._lower
        if np.any(width == 0):
            return 0.0
        return float(np.prod(width))

    def union(self, other: Set) -> Set:
        other = check_dim(self, other, "union")
        if isinstance(other, Box | BoxUnion):
            return BoxUnion([self, other], self.dim)
        return super().union(other)

    def intersection(self, other: Set) -> Set:
        other = check_dim(self, other, "intersection")
        if isinstance(other, Box):
            if self._empty or other._empty:
                return Box.empty(self.dim)
            lo = np.maximum(self._lower, other._lower)
            hi = np.minimum(self._upper, other._upper)
            if np.any(lo > hi):
                return Box.empty(self.dim)
            return Box(lo, hi)
        if isinstance(other, BoxUnion):
            return other.intersection(self)
        return super().intersection(other)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if self._empty:
            return np.zeros((0, self.dim)), np.zeros((0, self.dim))
        return self._lower[None, :], self._upper[None, :]

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        if isinstance(other, Box | BoxUnion):
            return _bounds_subset(self._bounds(), other._bounds())
        return None

    def __repr__(self) -> str:
        if self._empty:
            return f"Box.empty({self.dim})"
        return f"Box(lower={self._lower.tolist()}, upper={self._upper.tolist()})"


_Bounds = tuple[np.ndarray, np.ndarray]  # (lowers (k, dim), uppers (k, dim)) of k boxes


def _decompose(a: _Bounds, b: _Bounds) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Atom representatives of the bounds of ``a`` and ``b``, and both membership masks."""
    allb = np.concatenate([a[0], a[1], b[0], b[1]], axis=0)
    reps = [axis_representatives(allb[:, k]) for k in range(allb.shape[1])]
    return reps, cell_mask(a[0], a[1], reps), cell_mask(b[0], b[1], reps)


def _bounds_subset(a: _Bounds, b: _Bounds) -> tuple[bool, np.ndarray | None]:
    """Exact ``∪a ⊆ ∪b`` by the cell decomposition, with a witness point of ``∪a \\ ∪b``."""
    if a[0].shape[0] == 0:
        return True, None
    reps, ma, mb = _decompose(a, b)
    hits = np.argwhere(ma & ~mb)
    if hits.shape[0] == 0:
        return True, None
    return False, point_at(reps, hits[0])


def _merge_intervals(lo: np.ndarray, hi: np.ndarray) -> _Bounds:
    """Sorted disjoint union of closed 1-D intervals; intervals that touch or overlap merge."""
    order = np.lexsort((hi, lo))
    lo, hi = lo[order], hi[order]
    reach = np.maximum.accumulate(hi)  # right end of the union of intervals 0..i
    start = np.ones(lo.size, dtype=bool)
    start[1:] = lo[1:] > reach[:-1]  # a gap before interval i (closed: touching is no gap)
    group = np.cumsum(start) - 1
    out_lo = lo[start]
    out_hi = np.full(out_lo.size, -np.inf)
    np.maximum.at(out_hi, group, hi)
    return out_lo[:, None], out_hi[:, None]


# Above this many boxes, construction skips the O(k^2) pairwise simplification (dim >= 2).
_SIMPLIFY_MAX_BOXES = 2048


def _simplify_boxes(lo: np.ndarray, hi: np.ndarray) -> _Bounds:
    """Drop boxes inside another box and merge pairs whose union is a box (dim >= 2).

    Both steps keep the union unchanged; they only make ``repr`` readable and later cell
    decompositions cheaper. Repeated until no pair changes.
    """
    while 1 < lo.shape[0] <= _SIMPLIFY_MAX_BOXES:
        k = lo.shape[0]
        inside = np.all(lo[:, None] >= lo[None], axis=2) & np.all(hi[:, None] <= hi[None], axis=2)
        np.fill_diagonal(inside, False)
        same = inside & inside.T  # duplicates: keep the first of each
        drop = np.any(inside & ~same, axis=1) | np.any(np.triu(same), axis=0)
        if drop.any():
            lo, hi = lo[~drop], hi[~drop]
            continue
        # i, j merge when they agree on all axes but one and overlap or touch on that one
        agree = (lo[:, None] == lo[None]) & (hi[:, None] == hi[None])
        meet = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
        pairs = np.argwhere(np.triu((agree.sum(axis=2) >= lo.shape[1] - 1) & meet, 1))
        if pairs.shape[0] == 0:
            break
        used = np.zeros(k, dtype=bool)
        new_lo, new_hi = [], []
        for i, j in pairs:
            if used[i] or used[j]:
                continue
            used[i] = used[j] = True
            new_lo.append(np.minimum(lo[i], lo[j]))
            new_hi.append(np.maximum(hi[i], hi[j]))
        lo = np.concatenate([lo[~used], np.array(new_lo)], axis=0)
        hi = np.concatenate([hi[~used], np.array(new_hi)], axis=0)
    order = np.lexsort(tuple(np.concatenate([lo, hi], axis=1).T[::-1]))  # by lower[0] first
    return lo[order], hi[order]


class BoxUnion(Set):
    """Finite union of closed boxes with exact set algebra (cell decomposition).

    The capture-set iteration of Alg. 1 (``C_{k+1} = C_k ∪ Pre(q̂, C_k)`` until equal) on the
    line (Example 2) or in the two-agent position plane (Sec. V, Prop. 15) needs exact union,
    intersection, inclusion and equality; this type provides them.

    Decision procedure: per axis, collect the finite bounds ``b0 < ... < bm`` of all boxes
    involved; the atoms ``(-inf, b0), {b0}, (b0, b1), ..., {bm}, (bm, inf)`` have one
    representative float each. Membership in every box is constant on each product of atoms,
    so evaluating both operands at the ``prod(2 m_a + 1)`` representative points decides
    inclusion and equality exactly (over finite float64 points, see the module docstring), and
    a representative in ``A`` but not in ``B`` is a witness of ``A ⊄ B``. The cost grows as
    ``(2m+1)^dim``: meant for ``dim`` 1 and 2 (a few thousand bounds per axis at most).

    Construction drops empty boxes; in 1-D it merges into sorted disjoint intervals
    (``intervals()``), in higher dimension it drops boxes contained in another and merges pairs
    whose union is a box (up to 2048 boxes). ``complement`` is not provided: the complement of
    a closed set is open.

    Parameters
    ----------
    boxes : iterable of Box or BoxUnion
        The members (may be empty).
    dim : int, optional
        Ambient dimension; required when ``boxes`` is empty, checked otherwise.
    """

    __slots__ = ("_dim", "_lower", "_upper")

    def __init__(self, boxes: Iterable[Box | BoxUnion], dim: int | None = None) -> None:
        members = list(boxes)
        if dim is None:
            if not members:
                raise field_error(SetError, "dim", "must be given when boxes is empty")
            dim = members[0].dim if isinstance(members[0], Set) else None
        if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
            raise field_error(SetError, "dim", "must be an integer >= 1", dim)
        dim = int(dim)
        los, his = [np.zeros((0, dim))], [np.zeros((0, dim))]
        for i, b in enumerate(members):
            if not isinstance(b, Box | BoxUnion):
                raise field_error(SetError, f"boxes[{i}]", "must be a Box or BoxUnion", type(b).__name__)
            if b.dim != dim:
                raise field_error(SetError, f"boxes[{i}].dim", f"must equal dim {dim}", b.dim)
            lo, hi = b._bounds()
            los.append(lo)
            his.append(hi)
        self._set_bounds(np.concatenate(los, axis=0), np.concatenate(his, axis=0), dim)

    @classmethod
    def _from_arrays(cls, lo: np.ndarray, hi: np.ndarray, dim: int) -> BoxUnion:
        """Internal: from bound arrays of boxes already known to be valid and nonempty."""
        out = cls.__new__(cls)
        out._set_bounds(lo, hi, dim)
        return out

    def _set_bounds(self, lo: np.ndarray, hi: np.ndarray, dim: int) -> None:
        if lo.shape[0]:
            lo, hi = _merge_intervals(lo[:, 0], hi[:, 0]) if dim == 1 else _simplify_boxes(lo, hi)
        self._dim = dim
        self._lower = readonly(lo)
        self._upper = readonly(hi)

    @property
    def dim(self) -> int:
        return self._dim

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of the member boxes, shape ``(k, dim)`` (read-only)."""
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of the member boxes, shape ``(k, dim)`` (read-only)."""
        return self._upper

    @property
    def boxes(self) -> tuple[Box, ...]:
        """The member boxes after simplification."""
        return tuple(Box(lo, hi) for lo, hi in zip(self._lower, self._upper, strict=True))

    def __len__(self) -> int:
        return int(self._lower.shape[0])

    def _bounds(self) -> _Bounds:
        return self._lower, self._upper

    def contains(self, points: Any) -> np.ndarray:
        p = as_points(points, self._dim)
        if self._lower.shape[0] == 0:
            return np.zeros(p.shape[:-1], dtype=bool)
        if self._dim == 1:
            # disjoint sorted intervals: the only candidate is the last one starting at or before x
            x = p[..., 0]
            j = np.searchsorted(self._lower[:, 0], x, side="right") - 1
            ok = j >= 0
            return np.asarray(ok & (x <= self._upper[np.maximum(j, 0), 0]))
        out = np.zeros(p.shape[:-1], dtype=bool)
        for lo, hi in zip(self._lower, self._upper, strict=True):
            out |= np.all((p >= lo) & (p <= hi), axis=-1)
        return np.asarray(out)

    def union(self, other: Set) -> Set:
        other = check_dim(self, other, "union")
        if isinstance(other, Box | BoxUnion):
            return BoxUnion([self, other], self._dim)
        return super().union(other)

    def intersection(self, other: Set) -> Set:
        other = check_dim(self, other, "intersection")
        if isinstance(other, Box | BoxUnion):
            # (∪ A_i) ∩ (∪ B_j) = ∪ (A_i ∩ B_j), all pairs at once
            olo, ohi = other._bounds()
            lo = np.maximum(self._lower[:, None], olo[None]).reshape(-1, self._dim)
            hi = np.minimum(self._upper[:, None], ohi[None]).reshape(-1, self._dim)
            keep = np.all(lo <= hi, axis=1)
            return BoxUnion._from_arrays(lo[keep], hi[keep], self._dim)
        return super().intersection(other)

    def is_empty(self) -> bool:
        return self._lower.shape[0] == 0

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        if isinstance(other, Box | BoxUnion):
            return _bounds_subset(self._bounds(), other._bounds())
        return None

    def equals(self, other: Set) -> bool:
        other = check_dim(self, other, "equals")
        if isinstance(other, Box | BoxUnion):
            a, b = self._bounds(), other._bounds()
            if a[0].shape[0] == 0 or b[0].shape[0] == 0:
                return a[0].shape[0] == b[0].shape[0]
            _, ma, mb = _decompose(a, b)
            return bool(np.array_equal(ma, mb))
        return super().equals(other)

    def intervals(self) -> list[tuple[float, float]]:
        """1-D only: the sorted disjoint closed intervals ``[(lo, hi), ...]`` of the union."""
        if self._dim != 1:
            raise field_error(SetError, "dim", "must be 1 for intervals()", self._dim)
        return [(float(a), float(b)) for a, b in zip(self._lower[:, 0], self._upper[:, 0], strict=True)]

    def __repr__(self) -> str:
        if self._dim == 1:
            return f"interval_union({', '.join(repr(iv) for iv in self.intervals())})"
        inner = ", ".join(repr(b) for b in self.boxes)
        return f"BoxUnion([{inner}], dim={self._dim})"


def interval_union(*intervals: tuple[float, float]) -> BoxUnion:
    """1-D ``BoxUnion`` of the closed intervals ``[lo, hi]`` given as ``(lo, hi)`` pairs.

    ``interval_union((0, 1), (1, 2))`` equals ``interval_union((0, 2))``; no argument gives the
    empty subset of the line. Bounds may be ``±inf``; NaN or ``lo > hi`` raise ``SetError``
    naming ``intervals[i]``.

    Examples
    --------
    >>> from hmhs import interval_union
    >>> s = interval_union((0, 1), (0.5, 2), (3, 4))
    >>> s.intervals()
    [(0.0, 2.0), (3.0, 4.0)]
    >>> s.contains([[1.5], [2.5]]).tolist()
    [True, False]
    >>> interval_union((0, 1), (1, 2)) == interval_union((0, 2))     # exact equality
    True
    """
    boxes = []
    for i, iv in enumerate(intervals):
        arr = np.asarray(iv, dtype=float)
        if arr.shape != (2,):
            raise field_error(SetError, f"intervals[{i}]", "must be a (lo, hi) pair", iv)
        if np.isnan(arr).any() or arr[0] > arr[1]:
            raise field_error(SetError, f"intervals[{i}]", "must have lo <= hi, no NaN", iv)
        boxes.append(Box(arr[:1], arr[1:]))
    return BoxUnion(boxes, 1)
