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

Modules: ``base`` (the ``Set`` interface, lazy ``UnionSet`` / ``IntersectionSet``), ``boxes``
(``Box``, ``BoxUnion``, ``interval_union``), ``grid`` (``Grid``, ``GridSet``).

Examples
--------
>>> from hmhs.sets import Box
>>> a, b = Box([0, 0], [1, 1]), Box([1, 0], [2, 1])
>>> u = a | b                       # exact: a BoxUnion
>>> u.contains([[1.5, 0.5], [3.0, 0.0]])
array([ True, False])
>>> u.equals(Box([0, 0], [2, 1])), a.is_subset(u)
(True, True)
"""

from __future__ import annotations

from hmhs.sets.base import IntersectionSet, Set, UnionSet
from hmhs.sets.boxes import Box, BoxUnion, interval_union
from hmhs.sets.grid import Grid, GridSet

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
