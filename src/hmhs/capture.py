"""Capture sets of an estimator: Alg. 1, kernel sets and the abstraction, Lemma 1.

Every algorithm here is generic over the set type and over the predecessor operator: ``pre`` is
any callable ``pre(modes, target) -> Set`` returning ``Pre(q̂, target)`` (Def. 17) for the
differential inclusion of the estimate ``modes`` (Def. 10 (iii)). Three methods, which agree
wherever the plain fixed point terminates (Thm. 1, Thm. 4, Lemma 1):

``"fixed_point"``
    Alg. 1 on the estimator itself: ``S⁰ = (∅, …, ∅)``, ``S^{k+1} = G(S^k)`` with
    ``G_i(S) = Pre(q̂_i, ∪_{q̂_j ∈ R̂(q̂_i, Y)} S_j ∪ Bad)`` (ε ∈ Y, so ``j = i`` is included),
    until ``S^{k+1} = S^k`` (Thm. 1). Terminates if every kernel set has a maximal element
    (Thm. 3); otherwise it is run up to a bound and raises :class:`NonTerminationError`.
``"abstraction"``
    Alg. 1 on ``Hᵃ`` (Def. 21): one mode per kernel set, ``Preᵃ(qᵃ, S) = Pre(∪ ker(qᵃ), S)``
    (Prop. 13). Always terminates (Prop. 11) and gives ``Ĉ`` exactly (Thm. 4).
``"lemma1"``
    ``Ĉ_q̂ = Pre(Reach(q̂), Bad)`` (Lemma 1): one Pre computation per estimator mode.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from hmhs.errors import EstimatorError, NonTerminationError, field_error
from hmhs.estimator import Estimate, Estimator, format_estimate
from hmhs.sets import Set

PreOperator = Callable[[frozenset[str], Set], Set]
METHODS = ("abstraction", "fixed_point", "lemma1")


# --- kernel sets (Def. 20), Thm. 3, abstraction (Def. 21) -------------------------------------


def kernel_sets(estimator: Estimator) -> list[frozenset[Estimate]]:
    """Kernel sets of the estimator (Def. 20): the strongly connected components of ``R̂``'s graph.

    ``ker(q̂*)`` holds the estimates reachable from ``q̂*`` that can reach ``q̂*`` back. Returned in
    a topological order of the condensation (sources first).
    """
    graph = estimator.graph()
    condensation = nx.condensation(graph)
    order = nx.topological_sort(condensation)
    return [frozenset(condensation.nodes[c]["members"]) for c in order]


@dataclass(frozen=True)
class TerminationVerdict:
    """Outcome of the Thm. 3 check.

    Attributes
    ----------
    terminates : bool
        True if every kernel set has a maximal element w.r.t. ⊆, so Alg. 1 terminates (Thm. 3).
    maximal : dict
        For each kernel set that has one, its maximal element.
    offending : frozenset or None
        A kernel set without a maximal element, when ``terminates`` is False.
    """

    terminates: bool
    maximal: dict[frozenset[Estimate], Estimate]
    offending: frozenset[Estimate] | None


def termination_check(estimator: Estimator) -> TerminationVerdict:
    """Thm. 3: does every kernel set have a maximal element w.r.t. ⊆?

    "Maximal" is read as in the paper's Example 2: an element of the kernel that contains every
    other element of the kernel (a greatest element). Singleton kernels (acyclic parts) always
    have one.
    """
    maximal: dict[frozenset[Estimate], Estimate] = {}
    offending = None
    for kernel in kernel_sets(estimator):
        top = [q for q in kernel if all(other <= q for other in kernel)]
        if top:
            maximal[kernel] = top[0]
        elif offending is None:
            offending = kernel
    return TerminationVerdict(offending is None, maximal, offending)


@dataclass(frozen=True)
class Abstraction:
    """The abstraction ``Hᵃ`` of an estimator (Def. 21).

    Attributes
    ----------
    kernels : tuple of frozenset
        The abstract modes ``qᵃ``, one per kernel set (topological order, sources first).
    modes : tuple of frozenset of str
        For each abstract mode, the union of the original modes of its kernel: the estimate whose
        differential inclusion is ``f̂ᵃ`` (Def. 21 (iii)), so ``Preᵃ(qᵃ, S) = Pre(modes, S)``
        (Prop. 13).
    successors : dict
        ``Rᵃ(qᵃ, Yᵃ)``: abstract successors of each abstract mode, itself included.
    kernel_of : dict
        The kernel containing each estimate.
    """

    kernels: tuple[frozenset[Estimate], ...]
    modes: tuple[frozenset[str], ...]
    successors: dict[frozenset[Estimate], frozenset[frozenset[Estimate]]]
    kernel_of: dict[Estimate, frozenset[Estimate]]


def abstraction(estimator: Estimator) -> Abstraction:
    """Build ``Hᵃ`` (Def. 21): merge each kernel set into one mode."""
    kernels = tuple(kernel_sets(estimator))
    kernel_of = {q: k for k in kernels for q in k}
    successors = {
        k: frozenset({k} | {kernel_of[t] for q in k for t in estimator.successors(q)}) for k in kernels
    }
    modes = tuple(frozenset().union(*k) for k in kernels)
    return Abstraction(kernels, modes, successors, kernel_of)


# --- Alg. 1 -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TraceStep:
    """One step ``S^k`` of Alg. 1: the sets and which of them changed from ``S^{k-1}``."""

    iteration: int
    sets: dict[object, Set]
    changed: frozenset[object]


def _union(sets: Iterable[Set]) -> Set:
    items = list(sets)
    result = items[0]
    for s in items[1:]:
        result = result.union(s)
    return result


def algorithm1(
    nodes: Sequence[object],
    successors: Mapping[object, Iterable[object]],
    modes_of: Mapping[object, frozenset[str]],
    unsafe: Set,
    pre: PreOperator,
    max_iterations: int = 200,
    advice: str | None = None,
) -> tuple[dict[object, Set], list[TraceStep]]:
    """Alg. 1, generic: iterate ``S^{k+1} = G(S^k)`` from ``S⁰ = ∅`` to its fixed point (Thm. 1).

    Parameters
    ----------
    nodes : sequence
        The discrete states (estimates, or abstract modes).
    successors : mapping node -> iterable of nodes
        ``R̂(q̂_i, Y)``; should include the node itself (ε).
    modes_of : mapping node -> frozenset of str
        The estimate passed to ``pre`` for each node.
    unsafe : Set
        ``Bad``.
    pre : callable
        ``pre(modes, target) -> Set``.
    max_iterations : int
        Bound on the number of applications of ``G``.
    advice : str, optional
        What the :class:`NonTerminationError` suggests (default: the abstraction, Prop. 11).

    Returns
    -------
    sets : dict
        The fixed point ``(Ĉ_1, …, Ĉ_M)``.
    trace : list of TraceStep
        ``S¹, S², …``; the last step equals the one before it (nothing changed).

    Raises
    ------
    NonTerminationError
        If no fixed point is reached within ``max_iterations`` steps.
    """
    if max_iterations < 1:
        raise field_error(NonTerminationError, "max_iterations", "must be >= 1", max_iterations)
    current: dict[object, Set] | None = None  # S⁰ = (∅, …, ∅)
    trace: list[TraceStep] = []
    for k in range(1, max_iterations + 1):
        nxt: dict[object, Set] = {}
        for node in nodes:
            parts = [unsafe]
            if current is not None:
                parts += [current[j] for j in successors[node]]
            nxt[node] = pre(modes_of[node], _union(parts))
        if current is None:
            changed = frozenset(nodes)
        else:
            changed = frozenset(n for n in nodes if not nxt[n].equals(current[n]))
        trace.append(TraceStep(k, nxt, changed))
        if current is not None and not changed:
            return nxt, trace
        current = nxt
    if advice is None:
        advice = "use method='abstraction', which always terminates (Prop. 11, Thm. 4)"
    raise NonTerminationError(
        f"max_iterations: Alg. 1 reached no fixed point within {max_iterations} steps; {advice}"
    )


# --- the front door ---------------------------------------------------------------------------


@dataclass
class CaptureResult(Mapping[Estimate, Set]):
    """Capture sets ``Ĉ_q̂`` of every estimator mode, with how they were obtained.

    A read-only mapping from estimate (frozenset of mode names) to its capture set.

    Attributes
    ----------
    method : str
    sets : dict
    trace : list of TraceStep
        Alg. 1's steps (on the estimator for ``"fixed_point"``, on ``Hᵃ`` for ``"abstraction"``;
        for ``"lemma1"`` a single step).
    termination : TerminationVerdict
    """

    method: str
    sets: dict[Estimate, Set]
    trace: list[TraceStep] = field(default_factory=list)
    termination: TerminationVerdict | None = None

    def __getitem__(self, key: Iterable[str]) -> Set:
        return self.sets[frozenset(key)]

    def __iter__(self) -> Iterator[Estimate]:
        return iter(self.sets)

    def __len__(self) -> int:
        return len(self.sets)

    @property
    def iterations(self) -> int:
        """Number of Alg. 1 steps computed (the last one confirms the fixed point)."""
        return len(self.trace)


def capture_sets(
    estimator: Estimator,
    unsafe: Set,
    pre: PreOperator,
    method: str = "abstraction",
    system: object | None = None,
    max_iterations: int = 200,
) -> CaptureResult:
    """Capture sets ``Ĉ_q̂`` of every estimator mode (Problem 2).

    Parameters
    ----------
    estimator : Estimator
    unsafe : Set
        ``Bad``.
    pre : callable
        ``pre(modes, target) -> Set``, the predecessor operator of Def. 17.
    method : {"abstraction", "fixed_point", "lemma1"}
        See the module docstring.
    system : HiddenModeSystem, optional
        Needed by ``"lemma1"`` for ``Reach``; defaults to the estimator's system.
    max_iterations : int
        Bound for the plain fixed point.

    Returns
    -------
    CaptureResult

    Examples
    --------
    Example 2's system (see :class:`hmhs.model.HiddenModeSystem`) with the exact interval Pre:
    once the estimate is ``{b}`` (drift to the right) every state left of the second unsafe
    interval is captured; the three methods agree.

    >>> from hmhs import Box, Estimator, HiddenModeSystem, capture_sets, interval_union
    >>> from hmhs.pre.interval import IntervalMode, IntervalPre
    >>> modes = {"a": IntervalMode(1.0, -0.1, 0.1), "b": IntervalMode(0.2, 0.15, 0.3)}
    >>> h = HiddenModeSystem(
    ...     modes=["a", "b"], events=["s"], transitions={("a", "s"): "b"},
    ...     dynamics={q: (lambda m: lambda x, u, d: m.gain * u + d)(m) for q, m in modes.items()},
    ...     state_dim=1, control_set=Box([-0.5], [0.5]),
    ...     disturbance_set={q: Box([m.d_low], [m.d_high]) for q, m in modes.items()},
    ...     unsafe=interval_union((0.0, 1.0), (3.0, 4.0)))
    >>> ab, b = frozenset("ab"), frozenset("b")
    >>> est = Estimator(modes=[ab, b], events=["y_b"], transitions={(ab, "y_b"): b}, system=h)
    >>> pre = IntervalPre(modes, -0.5, 0.5)
    >>> result = capture_sets(est, h.unsafe, pre)               # abstraction (Def. 21, Thm. 4)
    >>> result[b].intervals()
    [(-inf, 4.0)]
    >>> all(capture_sets(est, h.unsafe, pre, method=m)[q] == result[q]
    ...     for m in ("fixed_point", "lemma1") for q in (ab, b))
    True
    """
    if method not in METHODS:
        raise field_error(EstimatorError, "method", f"must be one of {list(METHODS)}", method)
    verdict = termination_check(estimator)
    if method == "fixed_point":
        succ = {q: estimator.successors(q) for q in estimator.modes}
        advice = (
            "use method='abstraction', which always terminates (Prop. 11, Thm. 4)"
            if not verdict.terminates
            else "every kernel set has a maximal element (Thm. 3), so pre is not monotone or not "
            "idempotent; check it with hmhs.capture.check_pre, or raise max_iterations"
        )
        sets, trace = algorithm1(
            estimator.modes, succ, {q: q for q in estimator.modes}, unsafe, pre, max_iterations, advice
        )
        return CaptureResult(method, dict(sets), trace, verdict)
    if method == "abstraction":
        abst = abstraction(estimator)
        modes_of = dict(zip(abst.kernels, abst.modes, strict=True))
        # Hᵃ is acyclic up to self-loops, so this needs at most (longest path + 2) steps.
        bound = len(abst.kernels) + 2
        advice = (
            "on the abstraction this only happens when pre is not monotone in the target or "
            "not idempotent (Pre(q, Pre(q, S)) != Pre(q, S), Prop. 5); check pre with "
            "hmhs.capture.check_pre (a grid Pre is idempotent on its own GridCapture results)"
        )
        sets_a, trace = algorithm1(abst.kernels, abst.successors, modes_of, unsafe, pre, bound, advice)
        sets = {q: sets_a[abst.kernel_of[q]] for q in estimator.modes}
        return CaptureResult(method, sets, trace, verdict)
    system = system if system is not None else estimator.system
    if system is None:
        raise field_error(EstimatorError, "system", "method='lemma1' needs the system (for Reach)")
    sets = {q: pre(system.reach(q), unsafe) for q in estimator.modes}
    step = TraceStep(1, dict(sets), frozenset(estimator.modes))
    return CaptureResult(method, sets, [step], verdict)


@dataclass(frozen=True)
class PreCheck:
    """Outcome of :func:`check_pre`: which Prop. 5 properties held on the probe."""

    contains_target: bool
    monotone_in_target: bool
    monotone_in_modes: bool
    idempotent: bool

    @property
    def ok(self) -> bool:
        return self.contains_target and self.monotone_in_target and self.monotone_in_modes and self.idempotent


def check_pre(
    pre: PreOperator, modes: Iterable[str], bigger_modes: Iterable[str], target: Set, bigger_target: Set
) -> PreCheck:
    """Probe the properties Alg. 1's termination and Thm. 4 / Lemma 1 rely on (Prop. 5).

    ``S ⊆ Pre(q̂, S)``; ``Pre(q̂, S) ⊆ Pre(q̂, S')`` for ``S ⊆ S'``; ``Pre(q̂, S) ⊆ Pre(q̂', S)``
    for ``q̂ ⊆ q̂'``; ``Pre(q̂, Pre(q̂, S) ∪ S) = Pre(q̂, S)``. ``target ⊆ bigger_target`` and
    ``modes ⊆ bigger_modes`` are the caller's promise. Inclusions are decided with the sets'
    exact ``is_subset`` (GridSets: node masks).
    """
    q, q2 = frozenset(modes), frozenset(bigger_modes)
    p = pre(q, target)
    return PreCheck(
        contains_target=bool(target.is_subset(p)) if not hasattr(p, "mask") else _grid_contains(p, target),
        monotone_in_target=bool(p.is_subset(pre(q, bigger_target))),
        monotone_in_modes=bool(p.is_subset(pre(q2, target))),
        idempotent=bool(pre(q, target.union(p)).equals(p)),
    )


def _grid_contains(p: Set, target: Set) -> bool:
    """``target`` ⊆ ``p`` at the nodes of the GridSet ``p``."""
    nodes = p.grid.nodes()  # type: ignore[attr-defined]
    return bool(np.all(~target.contains(nodes) | p.contains(nodes)))


def describe_estimate(estimate: Iterable[str]) -> str:
    """``{a,b,c}`` style label of an estimate, for traces and reports."""
    return format_estimate(estimate)
