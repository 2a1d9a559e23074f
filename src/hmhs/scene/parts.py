"""The parts of a scene: an agent's modes, conflict zones, estimator and detection rule
(``hmhs.scene``), and the hidden-mode system and estimator derived from an agent (cached)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hmhs.capture import describe_estimate as _fmt
from hmhs.errors import EstimatorError, ModelError, field_error
from hmhs.kinematics import LongitudinalDynamics, check_finite, check_interval

if TYPE_CHECKING:
    from hmhs.estimator import DetectionRule, Estimator
    from hmhs.model import HiddenModeSystem

JointEstimate = tuple[frozenset[str], ...]


@dataclass(frozen=True)
class Mode:
    """A hidden driving mode: its nominal acceleration ``β`` (the agent's input is ``β + d``)."""

    name: str
    beta: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise field_error(ModelError, "name", "must be a non-empty string", self.name)
        object.__setattr__(self, "beta", check_finite(ModelError, f"{self.name}.beta", self.beta))


@dataclass(frozen=True)
class ConflictZone:
    """A conflict zone ``Z0 × Z``: ``ego = (lo, hi)`` on the controlled vehicle's path and
    ``agent = (lo, hi)`` on the agent's path (metres, closed intervals, ``lo < hi``)."""

    ego: tuple[float, float]
    agent: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "ego", check_interval(ModelError, "ego", self.ego))
        object.__setattr__(self, "agent", check_interval(ModelError, "agent", self.agent))


@dataclass(frozen=True)
class EstimatorSpec:
    """The discrete part of an agent's estimator (Def. 10), built by the scene.

    Parameters
    ----------
    modes : sequence of sets of mode names
        Estimator modes ``Q̂`` (the first is the initial estimate unless ``initial`` is given).
    events : sequence of str
        Estimator events ``Y`` without ε.
    transitions : mapping (estimate, event) -> estimate
        ``R̂``; unlisted pairs keep the estimate.
    initial : set of mode names, optional
    names : sequence of str, optional
        Display names of the estimator modes (default ``{a,b}`` style, sorted).
    """

    modes: tuple[frozenset[str], ...]
    events: tuple[str, ...]
    transitions: tuple[tuple[frozenset[str], str, frozenset[str]], ...]
    initial: frozenset[str] | None = None
    names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        modes = tuple(frozenset(m) for m in self.modes)
        object.__setattr__(self, "modes", modes)
        object.__setattr__(self, "events", tuple(self.events))
        trans = self.transitions
        if isinstance(trans, Mapping):
            trans = tuple((frozenset(k[0]), k[1], frozenset(v)) for k, v in trans.items())
        else:
            trans = tuple((frozenset(a), e, frozenset(b)) for a, e, b in trans)
        object.__setattr__(self, "transitions", trans)
        if self.initial is not None:
            object.__setattr__(self, "initial", frozenset(self.initial))
        if self.names is not None:
            names = tuple(self.names)
            if len(names) != len(modes):
                raise field_error(EstimatorError, "names", f"must hold {len(modes)} names", names)
            object.__setattr__(self, "names", names)


@dataclass(frozen=True)
class MovingAverageDetection:
    """Moving-average threshold events (Sec. VIII, generalised) for one agent.

    At each sample the scene's rule computes ``β̂ = (v(t) − v(t − T)) / T`` with the scene's
    ``window`` ``T`` and ``dt`` and emits, among the events with ``β̂ < θ_y − g``, the one with
    the lowest threshold (:class:`hmhs.detection.MovingAverageThresholdRule`). The step and the
    window are the scene's (never stored here), so the rule cannot be sampled at another step
    than the supervisor.

    Def. 10 (i) is checked when the scene is built: an event ``y`` fired at ``q̂`` rules out the
    modes ``q ∈ q̂ \\ R̂(q̂, y)``; while the agent is in ``q`` its past modes in the window can
    only be modes that reach ``q`` (``Pred*(q)``), each with acceleration at least
    ``min(0, k1 (β − d̄) − k2 vmax² − k3)`` (0 when saturated), so ``β̂`` is at least the
    minimum ``L_q`` of these; the scene requires ``θ_y <= L_q``.

    Parameters
    ----------
    thresholds : mapping event name -> θ, or sequence of (event name, θ)
    """

    thresholds: tuple[tuple[str, float], ...]

    def __post_init__(self) -> None:
        th = self.thresholds
        items = th.items() if isinstance(th, Mapping) else th
        clean = []
        for name, theta in items:
            if not isinstance(name, str):
                raise field_error(ModelError, "thresholds", "event names must be strings", name)
            clean.append((name, check_finite(ModelError, f"thresholds[{name!r}]", theta)))
        object.__setattr__(self, "thresholds", tuple(clean))


class DetectionSpec(Protocol):
    """What :attr:`Agent.detection` may hold: builds a rule from the scene (its ``dt``)."""

    def build(self, scene: Any, agent: int) -> DetectionRule: ...  # pragma: no cover


@dataclass(frozen=True)
class Agent:
    """One human-driven (uncontrolled) vehicle with hidden modes.

    Parameters
    ----------
    name : str
    dynamics : LongitudinalDynamics
        Its longitudinal model; its input is its acceleration ``β_q + d`` (``k1 = 1, k2 = k3 = 0``
        for a pure acceleration).
    modes : sequence of Mode
        Hidden modes (name, β).
    d_bar : float
        Disturbance bound, ``|d| <= d̄``, ``d̄ >= 0``.
    zones : sequence of ConflictZone
        Its conflict zone(s) with the controlled vehicle (at least one).
    transitions : mapping (mode, event) -> mode, optional
        Mode transitions ``R`` (uncontrolled events); none by default.
    initial_modes : set of mode names, optional
        ``q̄o`` (default: every mode).
    estimator : EstimatorSpec, optional
        Default: the trivial estimator (one estimate ``Reach(q̄o)``).
    detection : MovingAverageDetection or DetectionSpec, optional
        Default: none (the estimate never moves).
    envelope : (low, high), optional
        Physical acceleration envelope (m/s², e.g. emergency braking and full acceleration) for
        when the driver leaves the model: it must contain every mode band. With it, a model
        monitor that flags the agent (:mod:`hmhs.monitor`) makes the supervisor bound the agent
        by the envelope from then on; without it a flag is only recorded.
    """

    name: str
    dynamics: LongitudinalDynamics
    modes: tuple[Mode, ...]
    d_bar: float
    zones: tuple[ConflictZone, ...]
    transitions: tuple[tuple[str, str, str], ...] = ()
    initial_modes: frozenset[str] | None = None
    estimator: EstimatorSpec | None = None
    detection: Any = None
    envelope: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        n = self.name if isinstance(self.name, str) and self.name else None
        if n is None:
            raise field_error(ModelError, "name", "must be a non-empty string", self.name)
        if not isinstance(self.dynamics, LongitudinalDynamics):
            raise field_error(ModelError, f"{n}.dynamics", "must be a LongitudinalDynamics",
                              type(self.dynamics).__name__)
        modes = tuple(self.modes)
        if not modes or not all(isinstance(m, Mode) for m in modes):
            raise field_error(ModelError, f"{n}.modes", "must be a non-empty sequence of Mode",
                              modes)
        names = [m.name for m in modes]
        if len(set(names)) != len(names):
            raise field_error(ModelError, f"{n}.modes", "mode names must be unique", names)
        object.__setattr__(self, "modes", modes)
        d_bar = check_finite(ModelError, f"{n}.d_bar", self.d_bar)
        if d_bar < 0:
            raise field_error(ModelError, f"{n}.d_bar", "must be >= 0", d_bar)
        object.__setattr__(self, "d_bar", d_bar)
        zones = tuple(self.zones) if not isinstance(self.zones, ConflictZone) else (self.zones,)
        if not zones or not all(isinstance(z, ConflictZone) for z in zones):
            raise field_error(ModelError, f"{n}.zones",
                              "must be a non-empty sequence of ConflictZone", self.zones)
        object.__setattr__(self, "zones", zones)
        trans = self.transitions
        items = (((k[0], k[1]), v) for k, v in trans.items()) if isinstance(trans, Mapping) else (
            ((a, e), b) for a, e, b in trans)
        clean = []
        for (a, e), b in items:
            for m in (a, b):
                if m not in names:
                    raise field_error(ModelError, f"{n}.transitions[{a!r}, {e!r}]",
                                      f"unknown mode; modes are {names}", m)
            clean.append((a, e, b))
        object.__setattr__(self, "transitions", tuple(clean))
        if self.initial_modes is not None:
            init = frozenset(self.initial_modes)
            if not init or not init <= set(names):
                raise field_error(ModelError, f"{n}.initial_modes",
                                  f"must be a non-empty subset of {names}", sorted(init))
            object.__setattr__(self, "initial_modes", init)
        if self.estimator is not None and not isinstance(self.estimator, EstimatorSpec):
            raise field_error(ModelError, f"{n}.estimator", "must be an EstimatorSpec",
                              type(self.estimator).__name__)
        if self.envelope is not None:
            from hmhs.monitor import Envelope

            try:
                env = Envelope(*self.envelope)
            except ModelError as exc:
                raise ModelError(f"{n}.{exc}") from None
            except (TypeError, ValueError):
                raise field_error(ModelError, f"{n}.envelope", "must be (low, high) in m/s^2",
                                  self.envelope) from None
            lo, hi = self.accel_bounds(names)
            if not env.covers(lo, hi):
                raise field_error(ModelError, f"{n}.envelope",
                                  f"must contain every mode band [{lo!r}, {hi!r}]",
                                  (env.low, env.high))
            object.__setattr__(self, "envelope", (env.low, env.high))

    @property
    def mode_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modes)

    @property
    def beta(self) -> dict[str, float]:
        return {m.name: m.beta for m in self.modes}

    @property
    def bands(self) -> tuple[tuple[float, float], ...]:
        """Every mode's acceleration band ``[β − d̄, β + d̄]`` (what :mod:`hmhs.monitor` checks)."""
        return tuple((m.beta - self.d_bar, m.beta + self.d_bar) for m in self.modes)

    def accel_bounds(self, modes: Iterable[str]) -> tuple[float, float]:
        """``(min β − d̄, max β + d̄)`` over ``modes``: the input band (Def. 10 (iii), Prop. 15)."""
        b = [self.beta[q] for q in modes]
        return (min(b) - self.d_bar, max(b) + self.d_bar)


def agent_parts(a: Agent) -> tuple[HiddenModeSystem, Estimator, tuple]:
    try:
        hash(a)
    except TypeError:  # a custom, unhashable detection spec: no caching
        return _agent_parts_uncached(a)
    return _agent_parts_cached(a)


def _agent_parts_uncached(a: Agent) -> tuple[HiddenModeSystem, Estimator, tuple]:
    """System, validated estimator and Lemma 1 bounds of one agent, cached by its (frozen,
    hashable) spec: integrations rebuild scenes as vehicles come and go, mostly with agents seen
    before."""
    sys_ = _agent_system(a)
    est = _agent_estimator(a, sys_)
    if isinstance(a.detection, MovingAverageDetection):
        _check_thresholds(a, sys_, est)
    bounds = tuple((q, a.accel_bounds(sys_.reach(q))) for q in est.modes)
    return sys_, est, bounds


_agent_parts_cached = lru_cache(maxsize=4096)(_agent_parts_uncached)


def _agent_system(a: Agent) -> HiddenModeSystem:
    from hmhs.model import HiddenModeSystem
    from hmhs.sets import Box

    dyn = a.dynamics
    events = sorted({e for _, e, _ in a.transitions})

    def field_of(beta: float) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        def f(x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=float)
            acc = dyn.rate(x[..., 1], beta + np.asarray(d, dtype=float)[..., 0])
            return np.stack(np.broadcast_arrays(x[..., 1], acc), axis=-1)

        return f

    lo = min(z.agent[0] for z in a.zones)
    hi = max(z.agent[1] for z in a.zones)
    return HiddenModeSystem(
        modes=a.mode_names,
        events=events,
        transitions={(s, e): t for s, e, t in a.transitions},
        dynamics={m.name: field_of(m.beta) for m in a.modes},
        state_dim=2,
        control_set=Box([0.0], [0.0]),
        disturbance_set=Box([-a.d_bar], [a.d_bar]),
        unsafe=Box([lo, -np.inf], [hi, np.inf]),
        initial_modes=a.initial_modes,
        state_names=(f"p_{a.name}", f"v_{a.name}"),
    )


def _agent_estimator(a: Agent, sys_: HiddenModeSystem) -> Estimator:
    from hmhs.estimator import Estimator, trivial_estimator

    spec = a.estimator
    try:
        if spec is None:
            return trivial_estimator(sys_)
        return Estimator(
            modes=list(spec.modes), events=spec.events,
            transitions={(s, e): t for s, e, t in spec.transitions},
            initial=spec.initial, system=sys_,
        )
    except EstimatorError as exc:
        raise EstimatorError(f"{a.name}.estimator: {exc}") from None


def _check_thresholds(a: Agent, sys_: HiddenModeSystem, est: Estimator) -> None:
    """Def. 10 (i) for moving-average thresholds (argument on MovingAverageDetection)."""
    dyn = a.dynamics
    det = a.detection
    assert isinstance(det, MovingAverageDetection)
    floor = {
        m.name: min(0.0, dyn.k1 * (m.beta - a.d_bar) - dyn.k2 * dyn.vmax**2 - dyn.k3)
        for m in a.modes
    }
    lower = {q: min(floor[p] for p in a.mode_names if q in sys_.reach({p}))
             for q in a.mode_names}
    theta = dict(det.thresholds)
    for (source, event), target in est.transitions.items():
        if event not in theta:
            continue
        for q in sorted(source - target):
            if theta[event] > lower[q]:
                raise field_error(
                    EstimatorError, f"{a.name}.detection.thresholds[{event!r}]",
                    f"rules out mode {q!r} of {_fmt(source)} but its average acceleration can be "
                    f"as low as {lower[q]!r} (Def. 10 (i) needs threshold <= that)",
                    theta[event],
                )
