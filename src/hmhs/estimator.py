"""Mode estimators, Def. 10.

An estimator ``Ĥ = (Q̂, X, U, D, Y, R̂, f̂)`` turns the imperfect-information problem into a
perfect-information one: each estimator mode ``q̂`` is a SET of original modes, estimator events
``Y`` (the silent event ε included) move the estimate through ``R̂``, and inside ``q̂`` the system
evolves by the differential inclusion ``f̂(x, q̂, u, d) = ∪_{q∈q̂} f(x, q, u, d)`` (Def. 10 (iii)),
which the predecessor operators implement; this module holds the discrete part.

Def. 10 asks:

(i) correctness: every run of H has an event signal with ``q(t) ∈ q̂(t)`` (a semantic property of
    the detection rule; checked by simulation in the application tests);
(ii) ``R̂(q̂, y) ⊆ Reach(q̂)`` for every ``q̂`` and ``y``;
(iii) ``f̂`` is the union of the mode vector fields (by construction in ``hmhs.pre``);
and, so that (i) can hold whatever the hidden switches, for every ``q̂`` some event (ε counts,
``R̂(q̂, ε) = q̂``) gives ``R̂(q̂, y) = Reach(q̂)``. :meth:`Estimator.validate` checks everything
but (i), plus that the initial estimate contains q̄o.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import networkx as nx
import numpy as np

from hmhs.errors import EstimatorError, StateError, field_error
from hmhs.model import EPSILON

if TYPE_CHECKING:
    from hmhs.model import HiddenModeSystem

Estimate = frozenset[str]


def format_estimate(estimate: Iterable[str]) -> str:
    """``{a,b,c}``: an estimate written as its sorted set of modes."""
    return "{" + ",".join(sorted(estimate)) + "}"


_fmt = format_estimate  # short name for the many messages below


def _as_estimate(value: object, field_name: str) -> Estimate:
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise field_error(EstimatorError, field_name, "must be a set of mode names", value)
    estimate = frozenset(value)
    if not all(isinstance(m, str) for m in estimate):
        raise field_error(
            EstimatorError, field_name, "mode names must be strings", sorted(map(str, estimate))
        )
    return estimate


class Estimator:
    """The discrete part of an estimator ``Ĥ`` (Def. 10): ``Q̂``, ``Y`` and ``R̂``.

    Parameters
    ----------
    modes : sequence of iterables of str
        The estimator modes ``Q̂``; each is a set of original modes.
    events : sequence of str
        Estimator events ``Y`` without ε (``"eps"`` is implicit: ``R̂(q̂, ε) = q̂``).
    transitions : mapping (estimate, event) -> estimate
        ``R̂``; pairs not listed keep the estimate.
    initial : iterable of str, optional
        The initial estimate (default: the first mode).
    system : HiddenModeSystem, optional
        If given, :meth:`validate` runs against it now and it is kept for Lemma 1's ``Reach``.

    Raises
    ------
    EstimatorError
        Naming the offending estimate or ``(estimate, event)`` pair.

    Examples
    --------
    The intersection's estimator (Sec. VIII): ``{a,b,c} -> {b,c} -> {b}`` on the events
    ``y_cb`` (vehicle 2 no longer accelerates) and ``y_b`` (it brakes).

    >>> from hmhs import Estimator
    >>> abc, bc, b = frozenset("abc"), frozenset("bc"), frozenset("b")
    >>> est = Estimator(modes=[abc, bc, b], events=["y_cb", "y_b"],
    ...                 transitions={(abc, "y_cb"): bc, (abc, "y_b"): b, (bc, "y_b"): b})
    >>> sorted(est.update(abc, "y_cb"))
    ['b', 'c']
    >>> sorted(est.update(b, "y_cb"))                           # unlisted pairs keep the estimate
    ['b']
    >>> sorted(sorted(q) for q in est.successors(abc))
    [['a', 'b', 'c'], ['b'], ['b', 'c']]
    """

    def __init__(
        self,
        modes: Sequence[Iterable[str]],
        events: Sequence[str],
        transitions: Mapping[tuple[Iterable[str], str], Iterable[str]],
        initial: Iterable[str] | None = None,
        system: HiddenModeSystem | None = None,
    ) -> None:
        estimates = tuple(_as_estimate(m, f"modes[{i}]") for i, m in enumerate(modes))
        if not estimates:
            raise field_error(EstimatorError, "modes", "must hold at least one estimator mode")
        for i, estimate in enumerate(estimates):
            if not estimate:
                raise field_error(EstimatorError, f"modes[{i}]", "estimator mode must be non-empty")
        if len(set(estimates)) != len(estimates):
            raise field_error(EstimatorError, "modes", "estimator modes must be distinct")
        names = tuple(events)
        for i, name in enumerate(names):
            if not isinstance(name, str) or not name or name == EPSILON:
                raise field_error(
                    EstimatorError, f"events[{i}]", f"must be a non-empty string other than {EPSILON!r}", name
                )
        if len(set(names)) != len(names):
            raise field_error(EstimatorError, "events", "event names must be unique", list(names))

        known = set(estimates)
        table: dict[tuple[Estimate, str], Estimate] = {}
        for key, target in transitions.items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise field_error(EstimatorError, "transitions", "keys must be (estimate, event) pairs", key)
            source = _as_estimate(key[0], "transitions key")
            event = key[1]
            where = f"transitions[{_fmt(source)}, {event!r}]"
            if source not in known:
                raise field_error(EstimatorError, where, "source is not an estimator mode")
            target_set = _as_estimate(target, where)
            if event == EPSILON:
                if target_set != source:
                    raise field_error(
                        EstimatorError, where, "the silent event must keep the estimate", _fmt(target_set)
                    )
                continue
            if event not in names:
                raise field_error(EstimatorError, where, f"unknown event; events are {list(names)}")
            if target_set not in known:
                raise field_error(EstimatorError, where, "target is not an estimator mode", _fmt(target_set))
            table[(source, event)] = target_set

        start = estimates[0] if initial is None else _as_estimate(initial, "initial")
        if start not in known:
            raise field_error(EstimatorError, "initial", "must be one of the estimator modes", _fmt(start))

        self.modes: tuple[Estimate, ...] = estimates
        self.events: tuple[str, ...] = names
        self.transitions: dict[tuple[Estimate, str], Estimate] = table
        self.initial: Estimate = start
        self._index = {m: i for i, m in enumerate(estimates)}
        self._event_index = {EPSILON: 0, **{e: i + 1 for i, e in enumerate(names)}}
        tt = np.repeat(np.arange(len(estimates), dtype=np.int64)[:, None], 1 + len(names), axis=1)
        for (source, event), target in table.items():
            tt[self._index[source], self._event_index[event]] = self._index[target]
        tt.setflags(write=False)
        self.transition_table: np.ndarray = tt
        self.system = system
        if system is not None:
            self.validate(system)

    # --- discrete dynamics ---------------------------------------------------------------------

    def index(self, estimate: Iterable[str]) -> int:
        """Position of ``estimate`` in :attr:`modes` (the row of :attr:`transition_table`)."""
        key = frozenset(estimate)
        if key not in self._index:
            raise field_error(EstimatorError, "estimate", "is not an estimator mode", _fmt(key))
        return self._index[key]

    def event_index(self, event: str) -> int:
        """Column of ``event`` in :attr:`transition_table` (0 is ε)."""
        if event not in self._event_index:
            raise field_error(
                EstimatorError, "event", f"unknown event; events are {[EPSILON, *self.events]}", event
            )
        return self._event_index[event]

    def update(self, estimate: Iterable[str], event: str) -> Estimate:
        """``R̂(q̂, y)``; the silent event and unlisted pairs keep the estimate."""
        key = self.modes[self.index(estimate)]
        self.event_index(event)
        return self.transitions.get((key, event), key)

    def successors(self, estimate: Iterable[str]) -> frozenset[Estimate]:
        """``R̂(q̂, Y)``: every estimate one event away, ``q̂`` itself included (via ε)."""
        key = self.modes[self.index(estimate)]
        return frozenset({key} | {t for (s, _), t in self.transitions.items() if s == key})

    def graph(self) -> nx.DiGraph:
        """Transition graph of ``R̂`` (self-loops from ε omitted), nodes are the estimates."""
        g = nx.DiGraph()
        g.add_nodes_from(self.modes)
        for (source, event), target in self.transitions.items():
            if source != target:
                g.add_edge(source, target, event=event)
        return g

    # --- Def. 10 -----------------------------------------------------------------------------

    def validate(self, system: HiddenModeSystem | None = None) -> None:
        """Check Def. 10 against ``system`` (structure, (ii), the reset condition, q̄o).

        Raises
        ------
        EstimatorError
            Naming the estimate or the ``(estimate, event)`` pair that breaks the definition.
        """
        system = system if system is not None else self.system
        if system is None:
            raise field_error(EstimatorError, "system", "validate needs the system the estimator is for")
        q = set(system.modes)
        for estimate in self.modes:
            foreign = sorted(estimate - q)
            if foreign:
                raise field_error(
                    EstimatorError,
                    f"estimate {_fmt(estimate)}",
                    f"holds modes not in the system {sorted(q)}",
                    foreign,
                )
        for (source, event), target in self.transitions.items():
            allowed = system.reach(source)
            if not target <= allowed:
                raise field_error(
                    EstimatorError,
                    f"transitions[{_fmt(source)}, {event!r}]",
                    f"Def. 10 (ii) requires the target to be within Reach = {_fmt(allowed)}",
                    _fmt(target),
                )
        for estimate in self.modes:
            closure = system.reach(estimate)
            targets = {estimate} | {t for (s, _), t in self.transitions.items() if s == estimate}
            if closure not in targets:
                raise field_error(
                    EstimatorError,
                    f"estimate {_fmt(estimate)}",
                    f"Def. 10 needs an event resetting it to Reach = {_fmt(closure)} "
                    "(eps counts only if it is Reach-closed)",
                )
        if not system.initial_modes <= self.initial:
            raise field_error(
                EstimatorError,
                "initial",
                f"must contain the initial mode set {_fmt(system.initial_modes)} (Def. 10 (i) at t = 0)",
                _fmt(self.initial),
            )

    def __repr__(self) -> str:
        return f"Estimator(modes={[_fmt(m) for m in self.modes]}, events={list(self.events)})"


def trivial_estimator(system: HiddenModeSystem) -> Estimator:
    """The estimator that always exists (Def. 10): ``Q̂ = {q̄o, Reach(q̄o)}``.

    It starts at ``q̄o`` and the event ``"reset"`` moves it to ``Reach(q̄o)`` for ever; when q̄o is
    already Reach-closed the estimator has the single mode ``Reach(q̄o)``.
    """
    start = system.initial_modes
    closure = system.reach(start)
    if closure == start:
        return Estimator([start], [], {}, initial=start, system=system)
    return Estimator([start, closure], ["reset"], {(start, "reset"): closure}, initial=start, system=system)


@runtime_checkable
class DetectionRule(Protocol):
    """An event generator for :class:`OnlineEstimate`: measured data in, estimator events out.

    ``events`` receives one observation per batch element and returns, for each, the index of
    an estimator event (``Estimator.event_index``; 0 is ε).
    """

    def reset(self, batch: int) -> None:
        """Forget the history and prepare for ``batch`` parallel runs."""

    def events(self, observation: np.ndarray) -> np.ndarray:
        """Event indices, shape ``(batch,)``, for the newest observation."""


class OnlineEstimate:
    """The estimator run online over a batch: ``q̂ ← R̂(q̂, y)`` with ``y`` from a detection rule.

    Parameters
    ----------
    estimator : Estimator
    rule : DetectionRule
    batch : int
        Number of runs advanced in lockstep.
    """

    def __init__(self, estimator: Estimator, rule: DetectionRule, batch: int = 1) -> None:
        if batch < 1:
            raise field_error(StateError, "batch", "must be >= 1", batch)
        self.estimator = estimator
        self.rule = rule
        self.batch = int(batch)
        self.reset()

    def reset(self) -> None:
        """Start every run at the estimator's initial estimate."""
        self.rule.reset(self.batch)
        self.indices = np.full(self.batch, self.estimator.index(self.estimator.initial), dtype=np.int64)

    def update(self, observation: np.ndarray) -> np.ndarray:
        """Feed one observation per run; return the new estimate indices, shape ``(batch,)``."""
        events = np.asarray(self.rule.events(observation), dtype=np.int64).reshape(-1)
        if events.shape != (self.batch,):
            raise field_error(
                StateError, "events", f"detection rule must return {self.batch} event indices", events.shape
            )
        if events.min(initial=0) < 0 or events.max(initial=0) >= self.estimator.transition_table.shape[1]:
            raise field_error(StateError, "events", "event index out of range")
        self.indices = self.estimator.transition_table[self.indices, events]
        return self.indices

    @property
    def estimates(self) -> list[Estimate]:
        """The current estimate of each run."""
        return [self.estimator.modes[i] for i in self.indices]
