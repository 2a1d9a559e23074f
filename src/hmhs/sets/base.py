"""The ``Set`` interface, its lazy unions and intersections, and helpers shared by the set types.

See ``hmhs.sets`` for the semantics (finite float64 points, exact decisions). The helpers
(``as_points``, ``check_dim``, ...) serve ``hmhs.sets``' modules and are not public API.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np

from hmhs.errors import SetError, StateError, field_error

# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def as_points(points: Any, dim: int, field: str = "points") -> np.ndarray:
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


def readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.flags.writeable = False
    return arr


def check_dim(a: Set, b: object, op: str) -> Set:
    if not isinstance(b, Set):
        raise field_error(SetError, "other", f"must be an hmhs.sets.Set for {op}", type(b).__name__)
    if a.dim != b.dim:
        raise field_error(SetError, "other.dim", f"must equal {a.dim} for {op}", b.dim)
    return b


def step_out(b: float, direction: float) -> float | None:
    """A finite float strictly beyond ``b`` in ``direction`` (-1 or +1); None if there is none."""
    v = b + direction * max(1.0, abs(b))
    if not np.isfinite(v):
        with np.errstate(over="ignore"):  # nextafter(max float, inf) is inf: no float beyond
            v = float(np.nextafter(b, direction * np.inf))
    return float(v) if np.isfinite(v) else None


def axis_representatives(bounds: np.ndarray) -> np.ndarray:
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
    ends = [step_out(float(b[0]), -1.0), step_out(float(b[-1]), 1.0)]
    reps.append(np.array([e for e in ends if e is not None], dtype=float))
    return np.sort(np.concatenate(reps))


def cell_mask(lowers: np.ndarray, uppers: np.ndarray, reps: Sequence[np.ndarray]) -> np.ndarray:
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


def point_at(reps: Sequence[np.ndarray], idx: Sequence[int]) -> np.ndarray:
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
        check_dim(self, other, "union")
        return UnionSet(self, other)

    def intersection(self, other: Set) -> Set:
        """``self ∩ other``; exact types return an exact set, else a lazy ``IntersectionSet``."""
        check_dim(self, other, "intersection")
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
        other = check_dim(self, other, "is_subset")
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
        other = check_dim(self, other, "equals")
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
        other = check_dim(self, other, "is_subset")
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
        other = check_dim(self, other, "equals")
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
