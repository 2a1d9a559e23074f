"""Sets of states: the ``Set`` interface and its exact and grid implementations.

Capture sets (Def. 17-19), the unsafe set ``Bad`` and the control/disturbance boxes ``U``, ``D``
(Def. 1) are all subsets of ``X = R^n``. Alg. 1 iterates ``C_{k+1} = C_k ∪ Pre(q̂, C_k)`` and
stops when ``C_{k+1} = C_k``, so its termination test needs *exact* union and equality; this
module provides them for finite unions of closed boxes (``Box``, ``BoxUnion``) and for sets of
grid nodes (``GridSet``). Mixed-type operations give lazy ``UnionSet`` / ``IntersectionSet``,
whose ``contains`` is exact and whose exact queries raise ``SetError`` when they cannot be
decided.

Semantics. A set is a set of finite float64 points: ``contains`` refuses non-finite points, and
every exact decision (``is_empty``, ``is_subset``, ``equals``) is exact over the finite float64
points. (Two closed box families that differ only inside a gap narrower than one float spacing,
or only beyond ``±max float``, contain the same float points and are reported equal.)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from hmhs.errors import SetError, StateError, field_error

__all__ = [
    "Box",
    "BoxUnion",
    "Grid",
    "GridSet",
    "IntersectionSet",
    "Set",
    "UnionSet",
    "interval_union",
]


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _as_points(points: Any, dim: int, field: str = "points") -> np.ndarray:
    """Validate ``points`` as a float array of shape ``(..., dim)`` with finite entries."""
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise field_error(
            StateError, field, f"must be a numeric array of shape (..., {dim})", type(points).__name__
        ) from None
    if arr.ndim == 0 or arr.shape[-1] != dim:
        raise field_error(StateError, field, f"must have shape (..., {dim})", arr.shape)
    if not np.all(np.isfinite(arr)):
        bad = arr[~np.isfinite(arr)]
        raise field_error(StateError, field, f"must be finite, shape (..., {dim})", float(bad[0]))
    return arr


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.flags.writeable = False
    return arr


def _check_dim(a: Set, b: object, op: str) -> Set:
    if not isinstance(b, Set):
        raise field_error(SetError, "other", f"must be an hmhs.sets.Set for {op}", type(b).__name__)
    if a.dim != b.dim:
        raise field_error(SetError, "other.dim", f"must equal {a.dim} for {op}", b.dim)
    return b


def _step_out(b: float, direction: float) -> float | None:
    """A finite float strictly beyond ``b`` in ``direction`` (-1 or +1); None if there is none."""
    v = b + direction * max(1.0, abs(b))
    if not np.isfinite(v):
        with np.errstate(over="ignore"):  # nextafter(max float, inf) is inf: no float beyond
            v = float(np.nextafter(b, direction * np.inf))
    return float(v) if np.isfinite(v) else None


def _axis_representatives(bounds: np.ndarray) -> np.ndarray:
    """Representative coordinates of the atoms of one axis (cell decomposition).

    With the finite bounds ``b0 < ... < bm`` the atoms are ``(-inf, b0)``, ``{b0}``,
    ``(b0, b1)``, ..., ``{bm}``, ``(bm, inf)``; membership in any closed box with these bounds
    (or infinite ones) is constant on each atom, so one float per atom decides it. Atoms with no
    finite float (a gap between adjacent floats, or beyond ``±max float``) are omitted.
    """
    b = np.unique(bounds[np.isfinite(bounds)])
    if b.size == 0:
        return np.zeros(1)
    reps = [b]
    if b.size > 1:
        lo, hi = b[:-1], b[1:]
        mid = lo / 2 + hi / 2  # halves first: no overflow near max float
        bad = ~((mid > lo) & (mid < hi))
        mid[bad] = np.nextafter(lo[bad], hi[bad])
        reps.append(mid[(mid > lo) & (mid < hi)])
    ends = [_step_out(float(b[0]), -1.0), _step_out(float(b[-1]), 1.0)]
    reps.append(np.array([e for e in ends if e is not None], dtype=float))
    return np.sort(np.concatenate(reps))


def _cell_mask(lowers: np.ndarray, uppers: np.ndarray, reps: Sequence[np.ndarray]) -> np.ndarray:
    """Membership of the union of boxes ``[lowers[j], uppers[j]]`` at every atom representative.

    Returns a bool array of shape ``(len(reps[0]), ..., len(reps[d-1]))``; entry ``idx`` is
    whether the point ``(reps[0][idx0], ...)`` lies in some box. Built with a d-dimensional
    difference array (``+-1`` at the ``2^d`` corners of each box's index range, then a cumulative
    sum per axis), so the cost is ``O(k 2^d + prod(len(reps)))`` for ``k`` boxes.
    """
    shape = tuple(len(r) for r in reps)
    d = len(reps)
    if lowers.shape[0] == 0:
        return np.zeros(shape, dtype=bool)
    # index range [start, stop) of the representatives r with lower <= r <= upper, per axis
    starts = np.stack([np.searchsorted(reps[a], lowers[:, a], "left") for a in range(d)], axis=1)
    stops = np.stack([np.searchsorted(reps[a], uppers[:, a], "right") for a in range(d)], axis=1)
    keep = np.all(stops > starts, axis=1)
    starts, stops = starts[keep], stops[keep]
    diff = np.zeros(tuple(n + 1 for n in shape), dtype=np.int64)
    for corner in range(2**d):
        bits = [(corner >> a) & 1 for a in range(d)]
        idx = tuple(stops[:, a] if bits[a] else starts[:, a] for a in range(d))
        sign = -1 if sum(bits) % 2 else 1
        np.add.at(diff, idx, sign)
    for a in range(d):
        diff = np.cumsum(diff, axis=a)
    return diff[tuple(slice(0, n) for n in shape)] > 0


def _point_at(reps: Sequence[np.ndarray], idx: Sequence[int]) -> np.ndarray:
    return np.array([reps[a][i] for a, i in enumerate(idx)], dtype=float)


# ----------------------------------------------------------------------------------------------
# the interface
# ----------------------------------------------------------------------------------------------


class Set(ABC):
    """A subset of ``R^dim`` (states, inputs or disturbances; Def. 1).

    Subclasses implement ``dim`` and ``contains``; exact types also implement
    ``_is_subset_exact`` (and may override ``union`` / ``intersection`` / ``is_empty``).
    ``==`` is ``equals`` (set equality, not identity), so sets are unhashable.
    """

    __hash__ = None  # type: ignore[assignment]  # == is set equality, not identity

    @property
    @abstractmethod
    def dim(self) -> int:
        """Dimension ``n`` of the ambient space ``R^n``."""

    @abstractmethod
    def contains(self, points: Any) -> np.ndarray:
        """Membership of ``points`` (shape ``(..., dim)``) as a bool array of shape ``(...)``.

        A 1-D input of length ``dim`` is one point and gives a 0-d bool array. Raises
        ``StateError`` naming ``points`` for a wrong last dimension or non-finite entries.
        """

    # -- algebra -------------------------------------------------------------------------------

    def union(self, other: Set) -> Set:
        """``self ∪ other``; exact types return an exact set, otherwise a lazy ``UnionSet``."""
        _check_dim(self, other, "union")
        return UnionSet(self, other)

    def intersection(self, other: Set) -> Set:
        """``self ∩ other``; exact types return an exact set, else a lazy ``IntersectionSet``."""
        _check_dim(self, other, "intersection")
        return IntersectionSet(self, other)

    def __or__(self, other: Set) -> Set:
        return self.union(other)

    def __and__(self, other: Set) -> Set:
        return self.intersection(other)

    # -- exact queries -------------------------------------------------------------------------

    def is_empty(self) -> bool:
        """Whether the set has no point; raises ``SetError`` if it cannot be decided exactly."""
        raise field_error(SetError, type(self).__name__, "emptiness cannot be decided exactly")

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        """``(self ⊆ other, witness)`` for the ``other`` types this class decides, else None."""
        return None

    def is_subset(self, other: Set, witness: bool = False) -> bool | tuple[bool, np.ndarray | None]:
        """Whether ``self ⊆ other``.

        With ``witness=True`` returns ``(flag, point)`` where ``point`` is a point of ``self``
        not in ``other`` when ``flag`` is False (else None). Raises ``SetError`` naming both
        types when the inclusion cannot be decided exactly.
        """
        other = _check_dim(self, other, "is_subset")
        res = self._is_subset_exact(other)
        if res is None and isinstance(other, _LazySet):
            folded = other._fold()
            if folded is not None:
                res = self._is_subset_exact(folded)
            elif isinstance(other, IntersectionSet):
                # self ⊆ ∩ A_i  iff  self ⊆ A_i for every i (each must be decidable)
                res = (True, None)
                for member in other.sets:
                    ok, pt = _member_subset(self, member)
                    if not ok:
                        res = (False, pt)
                        break
        if res is None:
            raise field_error(
                SetError,
                "other",
                f"inclusion {type(self).__name__} ⊆ {type(other).__name__} cannot be decided exactly",
            )
        return res if witness else res[0]

    def equals(self, other: Set) -> bool:
        """Set equality ``self = other`` (both inclusions); ``SetError`` if not decidable."""
        other = _check_dim(self, other, "equals")
        return bool(self.is_subset(other)) and bool(other.is_subset(self))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Set):
            return NotImplemented
        return self.equals(other)

    def __ne__(self, other: object) -> bool:
        if not isinstance(other, Set):
            return NotImplemented
        return not self.equals(other)


def _member_subset(a: Set, b: Set) -> tuple[bool, np.ndarray | None]:
    """``a.is_subset(b, witness=True)`` with a typed result (helper for folding lazy sets)."""
    res = a.is_subset(b, witness=True)
    assert isinstance(res, tuple)
    return res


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
        self._lower = _readonly(lo)
        self._upper = _readonly(hi)
        self._empty = False

    @classmethod
    def empty(cls, dim: int) -> Box:
        """The empty subset of ``R^dim`` (stored with ``lower = +inf``, ``upper = -inf``)."""
        if int(dim) != dim or dim < 1:
            raise field_error(SetError, "dim", "must be an integer >= 1", dim)
        box = cls.__new__(cls)
        box._lower = _readonly(np.full(int(dim), np.inf))
        box._upper = _readonly(np.full(int(dim), -np.inf))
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
        p = _as_points(points, self.dim)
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
        other = _check_dim(self, other, "union")
        if isinstance(other, Box | BoxUnion):
            return BoxUnion([self, other], self.dim)
        return super().union(other)

    def intersection(self, other: Set) -> Set:
        other = _check_dim(self, other, "intersection")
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
    reps = [_axis_representatives(allb[:, k]) for k in range(allb.shape[1])]
    return reps, _cell_mask(a[0], a[1], reps), _cell_mask(b[0], b[1], reps)


def _bounds_subset(a: _Bounds, b: _Bounds) -> tuple[bool, np.ndarray | None]:
    """Exact ``∪a ⊆ ∪b`` by the cell decomposition, with a witness point of ``∪a \\ ∪b``."""
    if a[0].shape[0] == 0:
        return True, None
    reps, ma, mb = _decompose(a, b)
    hits = np.argwhere(ma & ~mb)
    if hits.shape[0] == 0:
        return True, None
    return False, _point_at(reps, hits[0])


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
        self._lower = _readonly(lo)
        self._upper = _readonly(hi)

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
        p = _as_points(points, self._dim)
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
        other = _check_dim(self, other, "union")
        if isinstance(other, Box | BoxUnion):
            return BoxUnion([self, other], self._dim)
        return super().union(other)

    def intersection(self, other: Set) -> Set:
        other = _check_dim(self, other, "intersection")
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
        other = _check_dim(self, other, "equals")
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
        object.__setattr__(self, "_lower", _readonly(lo))
        object.__setattr__(self, "_upper", _readonly(hi))
        object.__setattr__(self, "_shape", tuple(int(n) for n in shp.tolist()))
        object.__setattr__(self, "_spacing", _readonly((hi - lo) / (shp.astype(float) - 1.0)))
        axes = tuple(_readonly(np.linspace(lo[a], hi[a], self._shape[a])) for a in range(lo.size))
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
            object.__setattr__(self, "_nodes", _readonly(nodes))
        return self._nodes

    def nearest_index(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest node and whether each point lies in ``[lower, upper]``.

        Returns ``(index, inside)``: ``index`` int array ``(..., dim)`` clipped into the grid
        (ties half-way between two nodes go to the upper node), ``inside`` bool ``(...)``
        (closed box test).
        """
        p = _as_points(points, self.dim)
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
        self._mask = _readonly(m)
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
        other = _check_dim(self, other, "union")
        if isinstance(other, GridSet):
            self._same_grid(other, "union")
            return GridSet(self._grid, self._mask | other._mask, self._outside or other._outside)
        return super().union(other)

    def intersection(self, other: Set) -> Set:
        other = _check_dim(self, other, "intersection")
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
        below = _step_out(float(p[0]), -1.0)
        if below is None:  # lower[0] is -max float: step out above instead
            below = _step_out(float(self._grid.upper[0]), 1.0)
        p[0] = below
        return p

    def _is_subset_exact(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        if not isinstance(other, GridSet):
            return None
        self._same_grid(other, "is_subset")
        extra = self._mask & ~other._mask
        hits = np.argwhere(extra)
        if hits.shape[0]:
            return False, _point_at(self._grid.axes, hits[0])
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


# ----------------------------------------------------------------------------------------------
# lazy combinations
# ----------------------------------------------------------------------------------------------


class _LazySet(Set):
    """Shared part of ``UnionSet`` / ``IntersectionSet``."""

    __slots__ = ("_sets",)
    _symbol = "?"

    def __init__(self, *sets: Set) -> None:
        if not sets:
            raise field_error(SetError, "sets", "must contain at least one Set")
        flat: list[Set] = []
        for i, s in enumerate(sets):
            if not isinstance(s, Set):
                raise field_error(SetError, f"sets[{i}]", "must be an hmhs.sets.Set", type(s).__name__)
            if s.dim != sets[0].dim:
                raise field_error(SetError, f"sets[{i}].dim", f"must equal sets[0].dim {sets[0].dim}", s.dim)
            # flatten nested sets of the same kind: (A ∪ B) ∪ C = A ∪ B ∪ C
            flat.extend(s._sets if type(s) is type(self) else (s,))
        self._sets = tuple(flat)

    @property
    def sets(self) -> tuple[Set, ...]:
        return self._sets

    @property
    def dim(self) -> int:
        return self._sets[0].dim

    def _combine(self, a: Set, b: Set) -> Set:
        raise NotImplementedError

    def _fold(self) -> Set | None:
        """The members combined with their own exact ``union``/``intersection``; None if lazy."""
        acc = self._sets[0]
        for s in self._sets[1:]:
            acc = self._combine(acc, s)
            if isinstance(acc, _LazySet):
                return None
        return None if isinstance(acc, _LazySet) else acc

    def _types(self) -> str:
        return ", ".join(sorted({type(s).__name__ for s in self._sets}))

    def _undecidable(self, what: str) -> SetError:
        err = field_error(
            SetError,
            type(self).__name__,
            f"{what} cannot be decided exactly for members of types {self._types()}",
        )
        assert isinstance(err, SetError)
        return err

    def is_subset(self, other: Set, witness: bool = False) -> bool | tuple[bool, np.ndarray | None]:
        other = _check_dim(self, other, "is_subset")
        folded = self._fold()
        if folded is not None:
            return folded.is_subset(other, witness)
        res = self._lazy_subset(other)
        if res is None:
            raise self._undecidable("inclusion")
        return res if witness else res[0]

    def _lazy_subset(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        return None

    def equals(self, other: Set) -> bool:
        other = _check_dim(self, other, "equals")
        folded = self._fold()
        if folded is not None:
            return folded.equals(other)
        raise self._undecidable("equality")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(repr(s) for s in self._sets)})"


class UnionSet(_LazySet):
    """Lazy union ``A_1 ∪ ... ∪ A_k``: ``contains`` is exact (any member contains the point).

    ``is_empty`` is exact when every member's is; inclusion ``self ⊆ B`` is decided member-wise
    when every ``A_i ⊆ B`` is decidable; otherwise, unless the members fold into one exact set
    with their own ``union``, exact queries raise ``SetError`` naming the member types.
    """

    __slots__ = ()

    def _combine(self, a: Set, b: Set) -> Set:
        return a.union(b)

    def contains(self, points: Any) -> np.ndarray:
        out = self._sets[0].contains(points)
        for s in self._sets[1:]:
            out = out | s.contains(points)
        return np.asarray(out)

    def is_empty(self) -> bool:
        return all(s.is_empty() for s in self._sets)

    def _lazy_subset(self, other: Set) -> tuple[bool, np.ndarray | None] | None:
        # ∪ A_i ⊆ B  iff  A_i ⊆ B for every i
        for s in self._sets:
            try:
                ok, pt = _member_subset(s, other)
            except SetError:
                return None
            if not ok:
                return False, pt
        return True, None


class IntersectionSet(_LazySet):
    """Lazy intersection ``A_1 ∩ ... ∩ A_k``: ``contains`` is exact (every member contains it).

    Exact queries fold the members with their own ``intersection`` when that gives one exact
    set; otherwise they raise ``SetError`` naming the member types.
    """

    __slots__ = ()

    def _combine(self, a: Set, b: Set) -> Set:
        return a.intersection(b)

    def contains(self, points: Any) -> np.ndarray:
        out = self._sets[0].contains(points)
        for s in self._sets[1:]:
            out = out & s.contains(points)
        return np.asarray(out)

    def is_empty(self) -> bool:
        folded = self._fold()
        if folded is None:
            raise self._undecidable("emptiness")
        return folded.is_empty()
