"""Targets of the grid Pre: exact boxes and grid masks, outward rounding, provenance (``GridCapture``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hmhs.errors import SetError, field_error
from hmhs.sets import Box, BoxUnion, Grid, GridSet, IntersectionSet, Set, UnionSet


def target_parts(target: Set, grid: Grid) -> tuple[list[Box], np.ndarray | None]:
    """Split ``target`` into exact boxes and one grid mask (union of the GridSet parts)."""
    boxes: list[Box] = []
    mask: list[np.ndarray] = []

    def walk(s: Set) -> None:
        if isinstance(s, Box):
            if not s.is_empty():
                boxes.append(s)
        elif isinstance(s, BoxUnion):
            boxes.extend(b for b in s.boxes if not b.is_empty())
        elif isinstance(s, GridSet):
            if s.grid != grid:
                raise field_error(SetError, "target.grid", f"must equal the settings grid {grid!r}", s.grid)
            if s.outside:
                raise field_error(
                    SetError, "target.outside", "grid targets must not contain points beyond the grid"
                )
            mask.append(np.asarray(s.mask, dtype=bool))
        elif isinstance(s, UnionSet):
            for part in s.sets:
                walk(part)
        else:
            kind = "IntersectionSet" if isinstance(s, IntersectionSet) else type(s).__name__
            raise field_error(
                SetError, "target", "grid Pre needs a Box, BoxUnion, GridSet or a union of these", kind
            )

    if not isinstance(target, Set) or target.dim != grid.dim:
        raise field_error(SetError, "target", f"must be a Set of dimension {grid.dim}", target)
    walk(target)
    m = None
    if mask:
        m = np.logical_or.reduce(mask)
    return boxes, m


class GridCapture(GridSet):
    """A set-sound ``Pre(modes, target)`` computed by one grid operator, with its provenance.

    Fed back as (part of) a target of the *same* operator, for modes ``q̂ ⊇`` its modes ``q̂'``
    and a tube target that contains the one it was computed for, it is tested at the sampling
    instants only (its cells start captured), not along the tubes. Sound because the true
    ``Pre`` is monotone in the modes and the target and idempotent (Prop. 5):
    ``Pre(q̂', T_G) ⊆ Pre(q̂, T)`` for ``T_G ⊆ T``, so ``Pre(q̂, T ∪ Pre(q̂', T_G)) = Pre(q̂, T)``.
    The grid operator becomes idempotent on its own results, and Lemma 1 and the abstraction
    give the same grid sets on acyclic estimators (docs/grid.md, "one fixed point"). "Sound"
    here means: the result contains the true ``Pre`` of the true sets that the GridCaptures
    over-approximate (what Alg. 1 needs), not of the GridCapture cells read as a literal set.
    Set algebra is :class:`~hmhs.sets.GridSet`'s (a union of two of them is a plain GridSet,
    which is tested along the tubes: sound, less tight).
    """

    def __init__(
        self,
        grid: Grid,
        mask: Any,
        token: object,
        modes: frozenset[str],
        tube_boxes: tuple[Box, ...],
        tube_mask: np.ndarray | None,
    ) -> None:
        super().__init__(grid, mask)
        self.token = token
        self.modes = modes
        self.tube_boxes = tube_boxes
        self.tube_mask = tube_mask
        self.stats: dict[str, Any] = {}  # e.g. the sweeps of the fixed point


def _union_parts(target: Set) -> list[Set]:
    """The parts of ``target`` with nested unions flattened."""
    parts: list[Set] = []

    def walk(s: Set) -> None:
        if isinstance(s, UnionSet):
            for part in s.sets:
                walk(part)
        else:
            parts.append(s)

    walk(target)
    return parts


def _box_within(inner: Box, boxes: Sequence[Box]) -> bool:
    return any(np.all(b.lower <= inner.lower) and np.all(inner.upper <= b.upper) for b in boxes)


def split_target(
    target: Set, grid: Grid, token: object, modes: frozenset[str]
) -> tuple[list[Box], np.ndarray | None]:
    """The target parts tested along the tubes: exact boxes and one grid mask.

    Own earlier results (:class:`GridCapture` of this operator and these modes, whose tube
    target is inside this one) are left out: they are tested at the samples only (the captured
    cells start from :func:`target_cells`, which includes them).
    """
    parts = _union_parts(target)
    own = [
        p for p in parts if isinstance(p, GridCapture) and p.token is token and p.modes <= modes
    ]
    rest = [p for p in parts if not any(p is o for o in own)]
    boxes, mask = target_parts(UnionSet(*rest) if len(rest) > 1 else rest[0], grid) if rest else ([], None)
    keep_out = []
    for o in own:
        ok = all(_box_within(b, boxes) for b in o.tube_boxes)
        if o.tube_mask is not None:
            ok = ok and mask is not None and bool(np.all(o.tube_mask <= mask))
        if not ok:
            keep_out.append(o)
    for o in keep_out:  # not provably inside: tested along the tubes like any grid target
        m = np.asarray(o.mask, dtype=bool)
        mask = m if mask is None else (mask | m)
    return boxes, mask


def absorbing_part(target: Set, token: object, modes: frozenset[str]) -> GridCapture | None:
    """An own result ``G = Pre(q̂', T_G)`` in ``target`` with ``q̂' ⊇ modes`` that holds the rest.

    When every other part of ``target`` lies in ``T_G`` (boxes inside its tube boxes, masks
    inside its tube mask, own results for modes ``⊆ q̂'`` whose tube target lies in ``T_G``),
    then ``Pre(modes, target) = G`` for the true sets: from outside the true
    ``Pre(q̂', T_G)`` some control avoids ``T_G`` for ever against every mode signal in
    ``q̂' ⊇ modes`` (Def. 17), so it also never enters that set (it would be captured there),
    and the rest of the target lies in ``T_G ∪ G``; the cells outside ``G`` are certified so
    (Prop. 5: monotone in the modes, idempotent). Returns ``G`` or None.
    """
    parts = _union_parts(target)
    for g in parts:
        if not (isinstance(g, GridCapture) and g.token is token and g.modes >= modes):
            continue
        ok = True
        for r in parts:
            if r is g:
                continue
            if isinstance(r, GridCapture) and r.token is token and r.modes <= g.modes:
                in_mask = r.tube_mask is None or (
                    g.tube_mask is not None and bool(np.all(r.tube_mask <= g.tube_mask))
                )
                inside = in_mask and all(_box_within(b, g.tube_boxes) for b in r.tube_boxes)
            elif isinstance(r, Box):
                inside = r.is_empty() or _box_within(r, g.tube_boxes)
            elif isinstance(r, BoxUnion):
                inside = all(b.is_empty() or _box_within(b, g.tube_boxes) for b in r.boxes)
            elif isinstance(r, GridSet) and g.tube_mask is not None and r.grid == g.grid:
                inside = not r.outside and bool(np.all(np.asarray(r.mask, dtype=bool) <= g.tube_mask))
            else:
                inside = False
            if not inside:
                ok = False
                break
        if ok:
            return g
    return None


def target_cells(target: Set, grid: Grid, state_bounds: Box | None = None) -> np.ndarray:
    """Cells whose closed box ``node ± h/2`` meets ``target`` (outward rounding), ``grid.shape``.

    Box parts are rounded exactly; GridSet parts on the same grid are taken as they are.
    """
    boxes, mask = target_parts(target, grid)
    out = np.zeros(grid.shape, dtype=bool) if mask is None else mask.copy()
    x0, h, shape = grid.lower, grid.spacing, np.asarray(grid.shape)
    for b in boxes:
        lo, hi = b.lower.astype(float), b.upper.astype(float)
        if state_bounds is not None:
            lo = np.maximum(lo, state_bounds.lower)
            hi = np.minimum(hi, state_bounds.upper)
            if np.any(lo > hi):
                continue
        with np.errstate(invalid="ignore", over="ignore"):
            i_lo = np.ceil((lo - x0) / h - 0.5)
            i_hi = np.floor((hi - x0) / h + 0.5)
        i_lo = np.clip(np.nan_to_num(i_lo, nan=0, neginf=0, posinf=shape), 0, shape).astype(int)
        i_hi = np.clip(np.nan_to_num(i_hi, nan=-1, neginf=-1, posinf=shape - 1), -1, shape - 1).astype(int)
        if np.any(i_lo > i_hi):
            continue
        out[tuple(slice(a, b_ + 1) for a, b_ in zip(i_lo, i_hi, strict=True))] = True
    return out


def conservatism(cells: GridSet, nodes: GridSet, target: np.ndarray | None = None) -> dict[str, Any]:
    """How much of a grid capture set hangs on the discretisation (cheap, from two results).

    ``cells`` is the set-sound result (:meth:`GridPre.__call__ <hmhs.pre.grid.GridPre>`),
    ``nodes`` its node-level refinement on the same grid, ``target`` the mask of target cells
    (left out of the counts; ``None``: none).

    Returns a dict of counts over the captured non-target cells (``captured``):

    - ``freed``: cells whose *node* the node-level refinement proves safe (one more game step
      from the node point, sound at nodes). Their node lies outside the true ``Pre``: the cell
      set is provably conservative there, by the cell width. A lower bound on the cell set's
      excess at the nodes, not an upper one.
    - ``band``: cells with a safe face-neighbour, i.e. the one-cell layer along the computed
      boundary whose verdict a finer grid may change. With ``band_share = band / captured``
      it says how much of the set is boundary layer.
    - ``freed_share = freed / captured``.

    What it does not bound: cells captured deep inside the set through accumulated
    re-gridding (the drift near rest, which the hold certificate removes) are in neither
    count; only a finer grid, a longer step or a reference set reveals them. A large
    ``freed_share`` or ``band_share`` says the grid is coarse for this set.

    Examples
    --------
    >>> import numpy as np
    >>> from hmhs.sets import Grid, GridSet
    >>> g = Grid([0.0], [4.0], (5,))
    >>> cells = GridSet(g, np.array([False, False, True, True, True]))
    >>> nodes = GridSet(g, np.array([False, False, False, True, True]))
    >>> conservatism(cells, nodes, np.array([False, False, False, False, True]))["freed"]
    1
    """
    if not isinstance(cells, GridSet) or not isinstance(nodes, GridSet) or cells.grid != nodes.grid:
        raise field_error(SetError, "nodes", "must be a GridSet on the grid of cells", nodes)
    c = np.asarray(cells.mask, dtype=bool)
    t = np.zeros_like(c) if target is None else np.asarray(target, dtype=bool).reshape(c.shape)
    own = c & ~t
    safe = ~c
    near = np.zeros_like(c)
    for a in range(c.ndim):
        lo = [slice(None)] * c.ndim
        hi = [slice(None)] * c.ndim
        lo[a], hi[a] = slice(None, -1), slice(1, None)
        near[tuple(lo)] |= safe[tuple(hi)]
        near[tuple(hi)] |= safe[tuple(lo)]
    captured = int(own.sum())
    freed = int((own & ~np.asarray(nodes.mask, dtype=bool)).sum())
    band = int((own & near).sum())
    return {
        "captured": captured,
        "freed": freed,
        "band": band,
        "freed_share": freed / captured if captured else 0.0,
        "band_share": band / captured if captured else 0.0,
    }
