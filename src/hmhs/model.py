"""Hidden mode hybrid systems, Def. 1-5.

``H = (Q, X, U, D, Σ, R, f)``: a finite set of modes ``Q``, the state space ``X = R^n``, a control
box ``U``, a bounded disturbance box ``D`` (one for all modes, or one per mode), disturbance events
``Σ`` (the silent event ε is implicit, ``R(q, ε) = q``), a partial transition map ``R`` driven
only by those uncontrolled events (several may fire at one instant; no resets, no dwell times),
and one vector field per mode. The mode is never measured (Def. 4); the initial mode is only known
to lie in ``initial_modes`` (q̄o).

The model knows nothing of estimators or predecessor operators: those stages build on it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from hmhs.errors import ModelError, SetError, StateError, field_error
from hmhs.sets import Box, Set

EPSILON = "eps"
"""Name of the silent event ε: implicit in every event list, ``R(q, ε) = q`` (Def. 1)."""

VectorField = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _names(values: Iterable[str], field_name: str) -> tuple[str, ...]:
    names = tuple(values)
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name:
            raise field_error(ModelError, f"{field_name}[{i}]", "must be a non-empty string", name)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise field_error(ModelError, field_name, "names must be unique", dup)
    return names


def _check_box(box: object, field_name: str, dim: int | None = None) -> Box:
    """Accept a Box or a ``(lower, upper)`` pair; refuse empty, unbounded or non-finite boxes."""
    if not isinstance(box, Box):
        if isinstance(box, tuple | list) and len(box) == 2:
            try:
                box = Box(*box)
            except SetError as exc:
                raise ModelError(f"{field_name}: {exc}") from None
        else:
            raise field_error(
                ModelError,
                field_name,
                "must be an hmhs.sets.Box or a (lower, upper) pair",
                type(box).__name__,
            )
    if box.is_empty():
        raise field_error(ModelError, field_name, "must be a non-empty box")
    if not (np.all(np.isfinite(box.lower)) and np.all(np.isfinite(box.upper))):
        raise field_error(ModelError, field_name, "must be bounded (finite bounds)")
    if dim is not None and box.dim != dim:
        raise field_error(ModelError, field_name, f"must have dimension {dim}", box.dim)
    return box


def reach(transitions: Mapping[tuple[str, str], str], modes: Iterable[str]) -> frozenset[str]:
    """Modes reachable from ``modes`` through ``transitions``, ``modes`` included (Def. 5).

    Parameters
    ----------
    transitions : mapping (mode, event) -> mode
        The transition map ``R``.
    modes : iterable of str
        Starting set q̄.

    Returns
    -------
    frozenset of str
        ``Reach(q̄)``, the closure of q̄ under ``R``.
    """
    successors: dict[str, set[str]] = {}
    for (source, _event), target in transitions.items():
        successors.setdefault(source, set()).add(target)
    seen = set(modes)
    stack = list(seen)
    while stack:
        for nxt in successors.get(stack.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return frozenset(seen)


@dataclass(frozen=True, eq=False)
class HiddenModeSystem:
    """A hidden mode hybrid system ``H = (Q, X, U, D, Σ, R, f)`` (Def. 1-4).

    Parameters
    ----------
    modes : sequence of str
        The finite mode set ``Q``.
    events : sequence of str
        Disturbance events ``Σ`` without the silent event (``"eps"`` is implicit).
    transitions : mapping (mode, event) -> mode
        The partial transition map ``R``; pairs not listed keep the mode.
    dynamics : mapping mode -> callable
        ``f(x, u, d) -> xdot`` for each mode, vectorised over leading batch dimensions:
        ``x`` has shape ``(..., n)``, ``u`` ``(..., m)``, ``d`` ``(..., p)``.
    state_dim : int
        ``n``, the dimension of ``X = R^n``.
    control_set : Box
        ``U``.
    disturbance_set : Box or mapping mode -> Box
        ``D``, one box for every mode or one per mode (all of one dimension).
    unsafe : Set
        ``Bad ⊆ X``.
    initial_modes : iterable of str, optional
        q̄o, the set known to contain the initial mode (default: every mode).
    state_names : sequence of str, optional
        Names of the state coordinates (for reports and plots).

    Raises
    ------
    ModelError
        On unknown modes or events in ``transitions``, missing or non-callable vector fields,
        dimension mismatches, empty or unbounded boxes, non-finite values; the message names the
        field and the constraint.

    Examples
    --------
    Example 2's system on the line: in mode ``a`` the controller dominates, in ``b`` a drift to
    the right wins; the event ``s`` switches ``a -> b``.

    >>> from hmhs import Box, HiddenModeSystem, interval_union
    >>> h = HiddenModeSystem(
    ...     modes=["a", "b"], events=["s"], transitions={("a", "s"): "b"},
    ...     dynamics={"a": lambda x, u, d: u + d, "b": lambda x, u, d: 0.2 * u + d},
    ...     state_dim=1, control_set=Box([-0.5], [0.5]),
    ...     disturbance_set={"a": Box([-0.1], [0.1]), "b": Box([0.15], [0.3])},
    ...     unsafe=interval_union((0.0, 1.0), (3.0, 4.0)))
    >>> sorted(h.reach({"a"})), sorted(h.reach({"b"}))        # Def. 5
    (['a', 'b'], ['b'])
    >>> h.successor("a", "s")
    'b'
    """

    modes: tuple[str, ...]
    events: tuple[str, ...]
    transitions: Mapping[tuple[str, str], str]
    dynamics: Mapping[str, VectorField]
    state_dim: int
    control_set: Box
    disturbance_set: Box | Mapping[str, Box]
    unsafe: Set
    initial_modes: frozenset[str] = field(default=frozenset())
    state_names: tuple[str, ...] = field(default=())

    def __init__(
        self,
        modes: Sequence[str],
        events: Sequence[str],
        transitions: Mapping[tuple[str, str], str],
        dynamics: Mapping[str, VectorField],
        state_dim: int,
        control_set: Box,
        disturbance_set: Box | Mapping[str, Box],
        unsafe: Set,
        initial_modes: Iterable[str] | None = None,
        state_names: Sequence[str] | None = None,
    ) -> None:
        mode_names = _names(modes, "modes")
        if not mode_names:
            raise field_error(ModelError, "modes", "must hold at least one mode")
        event_names = _names(events, "events")
        if EPSILON in event_names:
            raise field_error(
                ModelError, "events", f"must not list the silent event {EPSILON!r} (it is implicit)"
            )
        mode_set = set(mode_names)
        event_set = set(event_names)

        if not isinstance(transitions, Mapping):
            raise field_error(ModelError, "transitions", "must map (mode, event) to a mode")
        clean: dict[tuple[str, str], str] = {}
        for key, target in transitions.items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise field_error(ModelError, "transitions", "keys must be (mode, event) pairs", key)
            source, event = key
            where = f"transitions[{source!r}, {event!r}]"
            if source not in mode_set:
                raise field_error(ModelError, where, f"unknown mode {source!r}; modes are {list(mode_names)}")
            if event == EPSILON:
                if target != source:
                    raise field_error(
                        ModelError, where, "the silent event must keep the mode (R(q, eps) = q)", target
                    )
                continue
            if event not in event_set:
                raise field_error(
                    ModelError, where, f"unknown event {event!r}; events are {list(event_names)}"
                )
            if target not in mode_set:
                raise field_error(
                    ModelError, where, f"unknown target mode {target!r}; modes are {list(mode_names)}"
                )
            clean[(source, event)] = target

        if not isinstance(state_dim, int | np.integer) or isinstance(state_dim, bool) or state_dim < 1:
            raise field_error(ModelError, "state_dim", "must be a positive integer", state_dim)
        state_dim = int(state_dim)

        if not isinstance(dynamics, Mapping):
            raise field_error(ModelError, "dynamics", "must map each mode to a vector field f(x, u, d)")
        for name in dynamics:
            if name not in mode_set:
                raise field_error(
                    ModelError, f"dynamics[{name!r}]", f"unknown mode; modes are {list(mode_names)}"
                )
        for name in mode_names:
            if name not in dynamics:
                raise field_error(ModelError, f"dynamics[{name!r}]", "missing vector field for this mode")
            if not callable(dynamics[name]):
                raise field_error(ModelError, f"dynamics[{name!r}]", "must be callable f(x, u, d)")

        control = _check_box(control_set, "control_set")
        if isinstance(disturbance_set, Mapping):
            boxes = {}
            for name in disturbance_set:
                if name not in mode_set:
                    raise field_error(ModelError, f"disturbance_set[{name!r}]", "unknown mode")
            for name in mode_names:
                if name not in disturbance_set:
                    raise field_error(ModelError, f"disturbance_set[{name!r}]", "missing box for this mode")
                boxes[name] = _check_box(disturbance_set[name], f"disturbance_set[{name!r}]")
            dims = {b.dim for b in boxes.values()}
            if len(dims) != 1:
                raise field_error(
                    ModelError, "disturbance_set", "all per-mode boxes must share one dimension", sorted(dims)
                )
            disturbance: Box | Mapping[str, Box] = dict(boxes)
        else:
            disturbance = _check_box(disturbance_set, "disturbance_set")

        if not isinstance(unsafe, Set):
            raise field_error(ModelError, "unsafe", "must be an hmhs.sets.Set", type(unsafe).__name__)
        if unsafe.dim != state_dim:
            raise field_error(ModelError, "unsafe", f"must have dimension state_dim={state_dim}", unsafe.dim)

        initial = frozenset(mode_names if initial_modes is None else initial_modes)
        if not initial:
            raise field_error(ModelError, "initial_modes", "must hold at least one mode")
        unknown = sorted(initial - mode_set)
        if unknown:
            raise field_error(
                ModelError, "initial_modes", f"unknown modes; modes are {list(mode_names)}", unknown
            )

        names = (
            tuple(state_names) if state_names is not None else tuple(f"x{i + 1}" for i in range(state_dim))
        )
        if len(names) != state_dim:
            raise field_error(
                ModelError, "state_names", f"must have state_dim={state_dim} entries", len(names)
            )

        set_ = object.__setattr__
        set_(self, "modes", mode_names)
        set_(self, "events", event_names)
        set_(self, "transitions", dict(clean))
        set_(self, "dynamics", dict(dynamics))
        set_(self, "state_dim", state_dim)
        set_(self, "control_set", control)
        set_(self, "disturbance_set", disturbance)
        set_(self, "unsafe", unsafe)
        set_(self, "initial_modes", initial)
        set_(self, "state_names", names)

    # --- queries -----------------------------------------------------------------------------

    @property
    def control_dim(self) -> int:
        """Dimension ``m`` of the control input."""
        return self.control_set.dim

    @property
    def disturbance_dim(self) -> int:
        """Dimension ``p`` of the disturbance."""
        return self.disturbance_for(self.modes[0]).dim

    def _check_modes(self, modes: Iterable[str], field_name: str = "modes") -> frozenset[str]:
        chosen = frozenset([modes] if isinstance(modes, str) else modes)
        unknown = sorted(chosen - set(self.modes))
        if unknown:
            raise field_error(ModelError, field_name, f"unknown modes; modes are {list(self.modes)}", unknown)
        return chosen

    def reach(self, modes: Iterable[str]) -> frozenset[str]:
        """``Reach(q̄)``: the modes reachable from ``modes`` through ``R``, ``modes`` included (Def. 5)."""
        return reach(self.transitions, self._check_modes(modes))

    def successor(self, mode: str, event: str) -> str:
        """``R(q, σ)``; unlisted pairs and the silent event keep the mode."""
        self._check_modes([mode], "mode")
        if event != EPSILON and event not in self.events:
            raise field_error(ModelError, "event", f"unknown event; events are {list(self.events)}", event)
        return self.transitions.get((mode, event), mode)

    def disturbance_for(self, mode: str) -> Box:
        """The disturbance box of ``mode``."""
        if isinstance(self.disturbance_set, Mapping):
            self._check_modes([mode], "mode")
            return self.disturbance_set[mode]
        return self.disturbance_set

    def vector_field(self, mode: str, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Evaluate ``f(x, mode, u, d)`` with shape checks on ``x`` (..., n)."""
        self._check_modes([mode], "mode")
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.state_dim,):
            raise field_error(StateError, "x", f"last dimension must be state_dim={self.state_dim}", x.shape)
        return np.asarray(self.dynamics[mode](x, np.asarray(u, dtype=float), np.asarray(d, dtype=float)))

    def graph(self) -> nx.MultiDiGraph:
        """The mode graph: one edge per transition, labelled with its event."""
        g = nx.MultiDiGraph()
        g.add_nodes_from(self.modes)
        for (source, event), target in self.transitions.items():
            g.add_edge(source, target, event=event)
        return g

    def __repr__(self) -> str:
        return (
            f"HiddenModeSystem(modes={list(self.modes)}, events={list(self.events)}, "
            f"transitions={len(self.transitions)}, state_dim={self.state_dim})"
        )
