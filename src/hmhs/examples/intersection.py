"""The intersection collision-avoidance application of Sec. IV-B and VIII (Fig. 3) as a ready model.

Two vehicles approach a shared conflict area along their own lanes. Vehicle 1 is controlled and
communicating; vehicle 2 is human driven and its driving mode q in {a (accelerate), c (coast),
b (brake)} is hidden (Sec. IV-B):

- vehicle 1, eq. (1): p̈1 = k1 u − k2 v1² − k3, u in [uL, uH], speed saturated to [vmin, vmax];
- vehicle 2, eq. (2): p̈2 = βq + d, |d| <= d̄, same saturation; R(a, σ) = c, R(c, σ) = b;
- x = (p1, v1, p2, v2); Bad = {x : p1 in [L1, U1] and p2 in [L2, U2]}.

The estimator of Sec. VIII has q̂1 = {a, b, c}, q̂2 = {b, c}, q̂3 = {b}; its events y_cb and y_b come
from the average acceleration of vehicle 2 over a window T (:class:`MovingAverageRule`). It is
acyclic, so Alg. 1 terminates (Thm. 3) and Ĉ_q̂ = Pre(Reach(q̂), Bad) (Lemma 1); each Pre is the
exact order-preserving one of Prop. 15 (``hmhs.pre.order``).

Values the paper gives (Fig. 3): L1 = L2 = 500, U1 = U2 = 550, U = [−1, 1], D = [−0.4, 0.4],
βa = 0.6, βc = 0, βb = −0.6. Values it leaves out, chosen here and documented on
:class:`IntersectionParams`: k1 = 1, k2 = 1e-4, k3 = 0, vmin = 2, vmax = 30 (m/s), dt = 0.1 s
(sampling period of the supervisor and the estimator), T = 1 s.

Public contract used by other tools: :func:`capture_sets` (mapping estimate -> capture set with
``contains``, ``pre_low``, ``pre_high``), :func:`supervisor`, :func:`closed_loop` and
:func:`default_scenario` (closed-loop simulation, ``hmhs.simulate``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hmhs import tolerances
from hmhs.capture import describe_estimate
from hmhs.detection import MovingAverageThresholdRule, SilentRule
from hmhs.errors import ConfigError, ModelError, field_error

if TYPE_CHECKING:  # imported lazily at run time: keeps `import hmhs.examples.intersection` light
    from hmhs.estimator import Estimator
    from hmhs.model import HiddenModeSystem
    from hmhs.pre.order import LongitudinalDynamics, TwoAgentGame
    from hmhs.simulate import Scenario, SimulationResult, TwoVehicleLoop
    from hmhs.supervisor.order import OrderSupervisor

#: Modes of vehicle 2 in the order of its mode chain a -> c -> b (Sec. IV-B).
MODES: tuple[str, str, str] = ("a", "c", "b")
#: The one disturbance event of H (σ* of Sec. IV-B): R(a, σ) = c, R(c, σ) = b.
SIGMA: str = "sigma"
#: Estimator events Y without ε (Sec. VIII).
Y_CB: str = "y_cb"
Y_B: str = "y_b"
#: Estimator modes of Sec. VIII, in index order q̂1, q̂2, q̂3.
Q1: frozenset[str] = frozenset({"a", "b", "c"})
Q2: frozenset[str] = frozenset({"c", "b"})
Q3: frozenset[str] = frozenset({"b"})
#: Display names: one rule for every estimate label, modes in alphabetical order
#: (``hmhs.capture.describe_estimate``; the paper writes q̂2 as {c, b}).
ESTIMATE_NAMES: dict[frozenset[str], str] = {q: describe_estimate(q) for q in (Q1, Q2, Q3)}
STATE_NAMES: tuple[str, str, str, str] = ("p1", "v1", "p2", "v2")


@dataclass(frozen=True)
class IntersectionParams:
    """Parameters of the intersection model (Sec. IV-B, VIII, Fig. 3).

    Parameters
    ----------
    L1, U1, L2, U2 : float
        Conflict intervals [L1, U1] of p1 and [L2, U2] of p2 (paper: 500, 550). Bad = [L1, U1] x
        [L2, U2] in the (p1, p2) plane.
    u_low, u_high : float
        Input range [uL, uH] of vehicle 1 (paper: [−1, 1]).
    d_bar : float
        Disturbance bound of vehicle 2, D = [−d̄, d̄] (paper: 0.4).
    beta_a, beta_c, beta_b : float
        Nominal accelerations of vehicle 2 in modes a, c, b (paper: 0.6, 0, −0.6).
    k1, k2, k3 : float
        Vehicle 1 longitudinal model p̈1 = k1 u − k2 v1² − k3 (eq. (1)). Not given in the paper;
        defaults k1 = 1 (u is an acceleration command in m/s²), k2 = 1e-4 (air drag of 0.09 m/s²
        at vmax = 30 m/s), k3 = 0 (static friction neglected; the paper's k3 > 0 is allowed).
    vmin, vmax : float
        Speed limits of both vehicles (eq. (1)-(2)). Not given in the paper; defaults 2 m/s (the
        vehicles never stop or reverse, so positions are strictly increasing and the first-
        coordinate speed is >= ζ = vmin > 0 as Prop. 15 requires) and 30 m/s.
    dt : float
        Sampling period (s) of the supervisor and the estimator: the input is held constant over
        each period. Not given in the paper; default 0.1 s.
    window : float
        Window T (s) of the moving-average acceleration β(t) = (v2(t) − v2(t − T)) / T (Sec. VIII).
        Must be a positive multiple of ``dt``. Not given in the paper; default 1 s.

    Raises
    ------
    ModelError
        A NaN/inf value, an inverted interval, ``vmin <= 0``, ``vmin >= vmax``, ``dt <= 0``,
        ``window`` not a positive multiple of ``dt``, ``k1 <= 0``, ``k2 < 0`` or ``k3 < 0``, or
        mode accelerations that break the correctness of the estimator's event rule:
        ``beta_a < d_bar`` (mode a could decelerate), ``beta_c < 0`` (mode c could brake harder than
        −d̄), or not ``beta_b < beta_c < beta_a``.

    Warns
    -----
    UserWarning
        When the paper's standing assumption d̄ < |βq| < 2 d̄ (q in {a, b}) fails but the event rule
        is still correct: ``beta_a == d_bar`` (a saturated-free mode a can then have zero
        acceleration), ``|beta_b| <= d_bar`` (mode b need not decelerate: y_b may never fire, the
        estimate can stay at {b, c}, Assumption 2 fails), or ``|beta_q| >= 2 d_bar``.

    Notes
    -----
    Why the thresholds of :class:`MovingAverageRule` are correct (Def. 10 (i)): in mode a the
    unsaturated acceleration is βa + d >= βa − d̄ >= 0 and saturation at vmax only gives 0, so v2
    never decreases while q = a; since a -> c -> b never returns to a, q(t) = a means q = a over the
    whole window and β(t) >= 0. Hence β < 0 rules a out. In modes a and c the acceleration is
    >= βc − d̄ >= −d̄ (or 0 when saturated), so q(t) in {a, c} gives β >= −d̄ and β < −d̄ rules out
    both a and c.
    """

    L1: float = 500.0
    U1: float = 550.0
    L2: float = 500.0
    U2: float = 550.0
    u_low: float = -1.0
    u_high: float = 1.0
    d_bar: float = 0.4
    beta_a: float = 0.6
    beta_c: float = 0.0
    beta_b: float = -0.6
    k1: float = 1.0
    k2: float = 1e-4
    k3: float = 0.0
    vmin: float = 2.0
    vmax: float = 30.0
    dt: float = 0.1
    window: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise field_error(ModelError, f.name, "must be a real number", value)
            if not math.isfinite(float(value)):
                raise field_error(ModelError, f.name, "must be finite", value)
        for lo, hi in (("L1", "U1"), ("L2", "U2"), ("u_low", "u_high"), ("vmin", "vmax")):
            if not getattr(self, lo) < getattr(self, hi):
                raise field_error(
                    ModelError, hi, f"must be > {lo} = {getattr(self, lo)!r}", getattr(self, hi)
                )
        if self.vmin <= 0:
            raise field_error(ModelError, "vmin", "must be > 0 (vehicles never stop)", self.vmin)
        if self.d_bar <= 0:
            raise field_error(ModelError, "d_bar", "must be > 0", self.d_bar)
        if self.k1 <= 0:
            raise field_error(ModelError, "k1", "must be > 0 (order preserving in u)", self.k1)
        for name in ("k2", "k3"):
            if getattr(self, name) < 0:
                raise field_error(ModelError, name, "must be >= 0", getattr(self, name))
        if self.dt <= 0:
            raise field_error(ModelError, "dt", "must be > 0", self.dt)
        if tolerances.steps_of(self.window, self.dt) is None:
            raise field_error(
                ModelError, "window", f"must be a positive multiple of dt = {self.dt!r}", self.window
            )
        if self.beta_a < self.d_bar:
            raise field_error(
                ModelError,
                "beta_a",
                f"must be >= d_bar = {self.d_bar!r} (mode a must never decelerate for the event "
                "rule to be correct)",
                self.beta_a,
            )
        if self.beta_c < 0:
            raise field_error(
                ModelError,
                "beta_c",
                "must be >= 0 (mode c must never brake harder than -d_bar for the event rule)",
                self.beta_c,
            )
        if not self.beta_b < self.beta_c < self.beta_a:
            raise field_error(ModelError, "beta_c", "must satisfy beta_b < beta_c < beta_a", self.beta_c)
        for name in ("beta_a", "beta_b"):
            beta = abs(getattr(self, name))
            if not self.d_bar < beta < 2 * self.d_bar:
                warnings.warn(
                    f"{name}: paper assumes d_bar < |{name}| < 2 d_bar (got {getattr(self, name)!r}"
                    f" with d_bar = {self.d_bar!r}); the event rule stays correct"
                    + (", but mode b may be indistinguishable from c" if name == "beta_b" else ""),
                    UserWarning,
                    stacklevel=3,
                )

    @property
    def window_steps(self) -> int:
        """Number of sampling periods in the window T."""
        return int(tolerances.steps_of(self.window, self.dt))

    @property
    def beta(self) -> dict[str, float]:
        """Nominal acceleration βq of vehicle 2 per mode."""
        return {"a": self.beta_a, "c": self.beta_c, "b": self.beta_b}

    def with_overrides(self, **overrides: Any) -> IntersectionParams:
        """Return a copy with some fields replaced (validated again)."""
        unknown = sorted(set(overrides) - {f.name for f in fields(self)})
        if unknown:
            raise field_error(ModelError, unknown[0], "is not a parameter of the intersection model")
        return replace(self, **overrides)

    def to_dict(self) -> dict[str, float]:
        """The parameters as a plain dict (for summary files)."""
        return {k: float(v) for k, v in asdict(self).items()}

    def scene(self) -> Any:
        """This model as an ``hmhs.scene.Scene`` of one agent (:func:`paper_intersection`):
        what a campaign (``hmhs.campaign``) builds its supervisors, estimators and capture sets
        from.

        Examples
        --------
        >>> from hmhs.examples.intersection import IntersectionParams
        >>> s = IntersectionParams().scene()
        >>> s.n_agents, s.agents[0].zones[0].ego, s.dt
        (1, (500.0, 550.0), 0.1)
        """
        return paper_intersection(self)


def params_or_default(params: IntersectionParams | None) -> IntersectionParams:
    if params is None:
        return IntersectionParams()
    if not isinstance(params, IntersectionParams):
        raise field_error(ModelError, "params", "must be an IntersectionParams", type(params).__name__)
    return params


# --- model ----------------------------------------------------------------------------------


def params_from_file(model: Any) -> IntersectionParams:
    """The ``IntersectionParams`` of a two-agent scenario file (``hmhs.config.ScenarioModel``) of
    this model's structure: what ``hmhs evaluate --config`` and ``hmhs falsify --config`` run for
    such a file (the same metrics per supervisor as the file's scene of one agent).

    The built-in model (``hmhs.examples.intersection``) fixes the modes a -> c -> b, one event,
    equal speed bounds, the estimator of Sec. VIII and the thresholds ``(0, −d̄)``.

    Raises
    ------
    ConfigError
        Naming the first field that departs from that structure.

    Examples
    --------
    >>> from hmhs import config
    >>> from hmhs.examples.intersection import IntersectionParams, params_from_file
    >>> params_from_file(config.load(config.example_path("intersection"))) == IntersectionParams()
    True
    """
    s = model.spec
    c, u = s.agents.controlled, s.agents.uncontrolled
    checks = [
        ("agents.uncontrolled.modes", list(u.modes) == ["a", "c", "b"]),
        ("agents.uncontrolled.transitions",
         {(t.source, t.target) for t in u.transitions} == {("a", "c"), ("c", "b")}
         and len({t.event for t in u.transitions}) == 1),
        ("agents.uncontrolled.vmin", (u.vmin, u.vmax) == (c.vmin, c.vmax)),
        ("agents.uncontrolled.initial_modes",
         u.initial_modes is None or set(u.initial_modes) == {"a", "b", "c"}),
        ("estimator.modes",
         [frozenset(q) for q in s.estimator.modes]
         == [frozenset("abc"), frozenset("cb"), frozenset("b")]),
        ("estimator.rule.thresholds",
         sorted(s.estimator.rule.thresholds.values()) == [-u.d_bar, 0.0]),
    ]
    for path, ok in checks:
        if not ok:
            raise field_error(ConfigError, path, "differs from the built-in intersection model's structure")
    return IntersectionParams(
        L1=c.conflict[0], U1=c.conflict[1], L2=u.conflict[0], U2=u.conflict[1],
        u_low=c.u_low, u_high=c.u_high, d_bar=u.d_bar,
        beta_a=u.modes["a"].beta, beta_c=u.modes["c"].beta, beta_b=u.modes["b"].beta,
        k1=c.k1, k2=c.k2, k3=c.k3, vmin=c.vmin, vmax=c.vmax, dt=s.supervisor.dt,
        window=s.estimator.rule.window,
    )


def system(params: IntersectionParams | None = None) -> HiddenModeSystem:
    """The HMHS H of Sec. IV-B: modes a, c, b, x = (p1, v1, p2, v2), eq. (1)-(2).

    Parameters
    ----------
    params : IntersectionParams, optional
        Model parameters (default: the paper's values and the documented defaults).

    Returns
    -------
    HiddenModeSystem
        Q = (a, c, b), Σ = {σ} with R(a, σ) = c and R(c, σ) = b, U = [uL, uH], D = [−d̄, d̄],
        Bad = the conflict box (4-D, speeds unconstrained), q̄o = {a, b, c}.
    """
    from hmhs.model import HiddenModeSystem
    from hmhs.sets import Box

    p = params_or_default(params)

    from hmhs.pre.order import two_agent_vector_field

    agent1, agent2 = agents(p)
    return HiddenModeSystem(
        modes=MODES,
        events=(SIGMA,),
        transitions={("a", SIGMA): "c", ("c", SIGMA): "b"},
        dynamics={q: two_agent_vector_field(agent1, agent2, b) for q, b in p.beta.items()},
        state_dim=4,
        control_set=Box([p.u_low], [p.u_high]),
        disturbance_set=Box([-p.d_bar], [p.d_bar]),
        unsafe=game(p).unsafe,
        initial_modes=("a", "b", "c"),
        state_names=STATE_NAMES,
    )


def agents(params: IntersectionParams | None = None) -> tuple[LongitudinalDynamics, LongitudinalDynamics]:
    """Longitudinal models of vehicle 1 (eq. (1)) and vehicle 2 (eq. (2), input = acceleration)."""
    from hmhs.pre.order import LongitudinalDynamics

    p = params_or_default(params)
    return (
        LongitudinalDynamics(p.vmin, p.vmax, k1=p.k1, k2=p.k2, k3=p.k3),
        LongitudinalDynamics(p.vmin, p.vmax, k1=1.0, k2=0.0, k3=0.0),
    )


def paper_intersection(params: Any = None, **overrides: float) -> Any:
    """The intersection of Sec. VIII as a scene (N = 1).

    Parameters
    ----------
    params : IntersectionParams, optional
        Default: ``IntersectionParams()``.
    **overrides : float
        Field overrides (``IntersectionParams.with_overrides``: validated, unknown names refused).

    Examples
    --------
    >>> from hmhs.examples.intersection import paper_intersection
    >>> s = paper_intersection(dt=0.05)
    >>> s.dt, s.agents[0].name, s.plan_family
    (0.05, 'vehicle2', 'constant')
    """
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

    p = IntersectionParams() if params is None else params_or_default(params)
    if overrides:
        p = p.with_overrides(**overrides)
    ego, car2 = agents(p)
    q1, q2, q3 = Q1, Q2, Q3
    agent = Agent(
        name="vehicle2",
        dynamics=car2,
        modes=tuple(Mode(q, p.beta[q]) for q in MODES),
        d_bar=p.d_bar,
        zones=(ConflictZone(ego=(p.L1, p.U1), agent=(p.L2, p.U2)),),
        transitions={("a", SIGMA): "c", ("c", SIGMA): "b"},
        initial_modes=frozenset(MODES),
        estimator=EstimatorSpec(
            modes=(q1, q2, q3),
            events=(Y_CB, Y_B),
            transitions={(q1, Y_CB): q2, (q1, Y_B): q3, (q2, Y_B): q3},
            initial=q1,
            names=tuple(ESTIMATE_NAMES[q] for q in (q1, q2, q3)),
        ),
        detection=MovingAverageDetection({Y_CB: 0.0, Y_B: -p.d_bar}),
    )
    return Scene(ego=ego, u_bounds=(p.u_low, p.u_high), agents=(agent,), dt=p.dt,
                 window=p.window, family="constant", name="paper-intersection")


def game(params: IntersectionParams | None = None) -> TwoAgentGame:
    """The two-agent order-preserving game of Def. 22 / Prop. 15 for the intersection."""
    from hmhs.pre.order import TwoAgentGame

    p = params_or_default(params)
    agent1, agent2 = agents(p)
    return TwoAgentGame(
        agent1=agent1,
        u_low=p.u_low,
        u_high=p.u_high,
        conflict1=(p.L1, p.U1),
        agent2=agent2,
        conflict2=(p.L2, p.U2),
    )


def accel_bounds(
    modes: frozenset[str] | set[str], params: IntersectionParams | None = None
) -> tuple[float, float]:
    """Bounds (min βq − d̄, max βq + d̄) of vehicle 2's acceleration over the mode set ``modes``.

    With the estimate frozen at a set of modes the mode switches arbitrarily inside it (f̂ of
    Def. 10 (iii)), so the acceleration is any signal with values in the union of the per-mode
    intervals [βq − d̄, βq + d̄]. Pre of Prop. 15 depends only on the two extremes (the extremal
    trajectories use constant a_low or a_high, and switching between them realises every
    intermediate position; see ``hmhs.pre.order``), so these bounds are all it needs, also for a
    non-contiguous union such as {a, b}.
    """
    p = params_or_default(params)
    modes = frozenset(modes)
    if not modes or not modes <= set(MODES):
        raise field_error(ModelError, "modes", f"must be a non-empty subset of {MODES}", sorted(modes))
    betas = [p.beta[q] for q in modes]
    return (min(betas) - p.d_bar, max(betas) + p.d_bar)


# --- estimator ------------------------------------------------------------------------------


def estimator(params: IntersectionParams | None = None, *, validate: bool = True) -> Estimator:
    """The estimator Ĥ of Sec. VIII, validated against Def. 10 on :func:`system`.

    Q̂ = (q̂1, q̂2, q̂3) = ({a,b,c}, {b,c}, {b}); Y = {y_cb, y_b} (ε implicit);
    R̂(q̂1, y_cb) = q̂2, R̂(q̂1, y_b) = q̂3, R̂(q̂2, y_b) = q̂3 (every other pair stays). The initial
    estimate is q̂1 = Reach(q̄o).
    """
    from hmhs.estimator import Estimator

    p = params_or_default(params)
    return Estimator(
        modes=[Q1, Q2, Q3],
        events=(Y_CB, Y_B),
        transitions={(Q1, Y_CB): Q2, (Q1, Y_B): Q3, (Q2, Y_B): Q3},
        initial=Q1,
        system=system(p) if validate else None,
    )


class MovingAverageRule(MovingAverageThresholdRule):
    """Event generator of Sec. VIII (a ``hmhs.estimator.DetectionRule``).

    At every sample t_k = k dt it computes the average acceleration of vehicle 2 over the window,
    β(t_k) = (v2(t_k) − v2(t_k − T)) / T, and emits

    - y_b  if β < −d̄ − g   (a and c ruled out),
    - y_cb if β < −g       (a ruled out; −d̄ − g <= β < −g),
    - ε    otherwise, and always before the window has been observed once (k < T/dt),

    where g = ``tolerances.guard(vmax / T, atol=EVENT_GUARD)`` is the guard band: a threshold must
    be cleared by g before a mode is ruled out, so rounding in the sampled speeds (of relative
    size ~1e-16 v2 / T) can never rule out the true mode. Correctness (Def. 10 (i)) is argued on
    :class:`IntersectionParams`. The paper's closed intervals put β = 0 in y_cb; the guard band
    moves that boundary case (and β = −d̄) to the conservative side.

    Parameters
    ----------
    params : IntersectionParams, optional
    estimator : Estimator, optional
        Only used to look up the event indices of y_cb and y_b (default: 1 and 2, the order of
        :func:`estimator`).
    speed_error : float
        Bound of vehicle 2's speed reading errors: every threshold moves down by 2 ē_v / T
        (``hmhs.detection.MovingAverageThresholdRule``, ``docs/noise.md``).

    Attributes
    ----------
    beta : np.ndarray
        Last computed β per episode (NaN before the window is full).
    """

    def __init__(self, params: IntersectionParams | None = None, estimator: Estimator | None = None,
                 speed_error: float = 0.0):
        self.params = params_or_default(params)
        if estimator is None:
            self.y_cb, self.y_b = 1, 2
        else:
            self.y_cb, self.y_b = estimator.event_index(Y_CB), estimator.event_index(Y_B)
        p = self.params
        super().__init__(p.window, p.dt, [(self.y_cb, 0.0), (self.y_b, -p.d_bar)], p.vmax,
                         speed_error=speed_error)


def set_membership_rule(
    params: IntersectionParams | None = None, estimator: Estimator | None = None,
    speed_error: float = 0.0,
) -> Any:
    """The exact Def. 7 rule (``hmhs.set_membership.SetMembershipRule``) for vehicle 2.

    The chain a -> c -> b with (βa, βc, βb); event y_cb rules a out, y_b rules a and c out.
    ``estimator`` only supplies the event indices (default 1 and 2, the order of
    :func:`estimator`). ``speed_error``: bound of the speed reading errors (``docs/noise.md``).
    """
    from hmhs.set_membership import SetMembershipRule

    p = params_or_default(params)
    events = [1, 2] if estimator is None else [estimator.event_index(Y_CB), estimator.event_index(Y_B)]
    return SetMembershipRule(agents(p)[1], [p.beta[q] for q in MODES], p.d_bar, p.dt, events,
                             speed_error=speed_error)


# --- capture sets and supervisor ------------------------------------------------------------


def pre_operator(params: IntersectionParams | None = None):
    """Pre(q̄, Bad) of Prop. 15 for a set of modes q̄ (``hmhs.pre.order.order_pre_operator``)."""
    from hmhs.pre.order import order_pre_operator

    p = params_or_default(params)
    return order_pre_operator(game(p), lambda modes: accel_bounds(modes, p))


def capture_sets(params: IntersectionParams | None = None) -> Mapping[frozenset[str], Any]:
    """Capture sets Ĉ_q̂ of the three estimator modes (Lemma 1 + Prop. 15).

    Computed by ``hmhs.capture.capture_sets(..., method="lemma1")``: Ĉ_q̂ = Pre(Reach(q̂), Bad),
    each Pre the exact order-preserving one (vehicle 2's acceleration bounds of Reach(q̂)).

    Returns
    -------
    Mapping[frozenset[str], OrderCaptureSet]
        q̂ -> Ĉ_q̂ (keys q̂1, q̂2, q̂3 as frozensets of mode names). Each value has
        ``contains(states (N, 4)) -> (N,)`` and ``pre_low`` / ``pre_high`` (the sets Pre_L, Pre_H of
        Prop. 15, same ``contains``). Ĉ_{b} ⊆ Ĉ_{b,c} ⊆ Ĉ_{a,b,c} (Prop. 5 (iv)).

    Examples
    --------
    >>> import numpy as np
    >>> from hmhs.examples import intersection as ix
    >>> sets = ix.capture_sets()
    >>> x = np.array([408.0, 15.0, 398.0, 12.0])               # (p1, v1, p2, v2)
    >>> {"".join(sorted(q)): bool(s.contains(x)) for q, s in sets.items()}
    {'abc': True, 'bc': True, 'b': False}
    """
    from hmhs.capture import capture_sets as _capture_sets

    p = params_or_default(params)
    sys_ = system(p)
    est = estimator(p)
    return _capture_sets(est, sys_.unsafe, pre_operator(p), method="lemma1", system=sys_)


def supervisor(params: IntersectionParams | None = None) -> OrderSupervisor:
    """The least restrictive supervisor of eq. (3)-(4), sampled at ``dt`` (``OrderSupervisor``).

    Keys are the estimator modes q̂ with vehicle 2's acceleration bounds of Reach(q̂) (Lemma 1).

    Examples
    --------
    The state of :func:`capture_sets`' example is captured for ``{a,b,c}`` but not for ``{b}``:
    with the mode unknown the driver's input is overridden, once vehicle 2 is known to brake it
    passes.

    >>> import numpy as np
    >>> from hmhs.examples import intersection as ix
    >>> sup = ix.supervisor()
    >>> x = np.array([408.0, 15.0, 398.0, 12.0])
    >>> sup.decide(frozenset("abc"), x, u_desired=0.3)
    SupervisorDecision(u=1.0, overridden=True)
    >>> sup.decide(frozenset("b"), x, u_desired=0.3)
    SupervisorDecision(u=0.3, overridden=False)
    """
    from hmhs.supervisor.order import OrderSupervisor

    p = params_or_default(params)
    sys_ = system(p)
    est = estimator(p)
    bounds = {q: accel_bounds(sys_.reach(q), p) for q in est.modes}
    return OrderSupervisor(game(p), bounds, p.dt)


# --- closed loop ----------------------------------------------------------------------------


def closed_loop(
    params: IntersectionParams | None = None,
    *,
    supervised: bool = True,
    estimation: bool = True,
    measurement: Any = None,
) -> TwoVehicleLoop:
    """Everything ``hmhs.simulate.simulate`` needs for this model.

    Parameters
    ----------
    params : IntersectionParams, optional
    supervised : bool
        Include the supervisor (False: the driver of vehicle 1 alone).
    estimation : bool
        Run the moving-average detection rule (False: :class:`SilentRule`, the estimate stays
        at {a, b, c}).
    measurement : hmhs.measurement.ErrorSetting, optional
        Noisy, delayed sensing (docs/noise.md): the supervised loop decides for every state
        consistent with the readings (``TwoVehicleLoop.measurement``; robust, or ignoring the
        errors for ``robust=False``) and the rule, whose thresholds allow for the speed error
        when robust, sees the readings.
    """
    from hmhs.simulate import TwoVehicleLoop

    p = params_or_default(params)
    est = estimator(p)
    agent1, agent2 = agents(p)
    if not supervised:
        measurement = None
    ev = float(measurement.model.errors(2)[1][1]) if measurement is not None and measurement.robust else 0.0
    return TwoVehicleLoop(
        agent1=agent1,
        agent2=agent2,
        conflict1=(p.L1, p.U1),
        conflict2=(p.L2, p.U2),
        u_bounds=(p.u_low, p.u_high),
        modes=MODES,
        beta=tuple(p.beta[q] for q in MODES),
        d_bar=p.d_bar,
        dt=p.dt,
        estimator=est,
        rule_factory=(lambda: MovingAverageRule(p, est, speed_error=ev)) if estimation else SilentRule,
        supervisor=supervisor(p) if supervised else None,
        capture=capture_sets(p),
        estimate_names=tuple(ESTIMATE_NAMES[q] for q in est.modes),
        measurement=measurement,
    )


def roadmap(params: IntersectionParams | None = None, half_window: float = 100.0) -> Any:
    """Top-down geometry for ``hmhs.plot.plot_topdown``: two perpendicular roads.

    Vehicle 1 drives east along y = 0, vehicle 2 north along x = 0; the crossing square is the
    conflict box, so each road is as wide as the other vehicle's conflict interval is long
    (Bad = both vehicles' fronts inside their intervals). Positions p_i map to x = p1 − c1 and
    y = p2 − c2 with c_i the interval midpoints. The model's vehicles are points (the 50 m box
    holds their extent), so the rectangles (12 m x 6 m) only mark where they are.
    """
    from hmhs.plot import Lane, RoadMap

    p = params_or_default(params)
    c1, c2 = 0.5 * (p.L1 + p.U1), 0.5 * (p.L2 + p.U2)
    size = {"length": 12.0, "width": 6.0}
    lanes = (Lane.straight("vehicle 1", (-c1, 0.0), 0.0, 0.0, 2.0 * c1 + 2000.0, **size),
             Lane.straight("vehicle 2", (0.0, -c2), 90.0, 0.0, 2.0 * c2 + 2000.0, **size))
    h = float(half_window)
    return RoadMap(lanes, max(p.U1 - p.L1, p.U2 - p.L2), (-h, h, -h, h))


#: Default scenario of ``hmhs run intersection``; see :func:`default_scenario`.
DEFAULT_INITIAL_STATE: tuple[float, float, float, float] = (290.0, 10.0, 60.0, 25.0)
DEFAULT_SWITCH_TIMES: tuple[float, float] = (3.0, 5.0)
DEFAULT_DESIRED_INPUT: float = 0.4
DEFAULT_DURATION: float = 40.0
#: Separation (m) below which an unsupervised run counts as a near miss.
NEAR_MISS_MARGIN: float = 5.0


def default_scenario(duration: float = DEFAULT_DURATION, seed: int = 0) -> Scenario:
    """The default scenario of ``hmhs run intersection`` (the paper gives no initial conditions).

    - Vehicle 1 starts at p1 = 290 m (210 m before the conflict zone [500, 550]) at 10 m/s; its
      driver wants the constant input u = 0.4 (a gentle acceleration).
    - Vehicle 2 starts at p2 = 60 m (440 m before the zone) at 25 m/s. Its hidden driver
      accelerates (mode a) until t = 3 s, coasts (c) until t = 5 s, then brakes (b); the
      disturbance is uniform on [−d̄, d̄], drawn per step from ``seed``.
    - The initial state lies outside Ĉ_{a,b,c}: the supervisor can guarantee safety.

    What a run shows (default parameters, seed 0; numbers from ``hmhs run intersection``):
    without the supervisor the driver's input collides (vehicle 2 enters the zone while vehicle
    1 is still in it). With it, under q̂1 = {a, b, c} vehicle 2 might keep accelerating at up to
    1 m/s², so the supervisor overrides early (it pushes vehicle 1 harder for ~2 s to keep the
    option of clearing the zone before vehicle 2's earliest arrival). The estimator rules out a
    at ~4.9 s (q̂2 = {b, c}) and c at ~5.6 s (q̂3 = {b}); the capture set shrinks, the driver's
    own input stays admissible and vehicle 1 crosses first, without further overrides. With the
    estimate frozen at {a, b, c} (no estimator) the supervisor instead has to abort and brake
    vehicle 1 to let vehicle 2 pass (seed 0: 149 overrides instead of 21; vehicle 1 occupies the
    zone during 21.1-32.1 s instead of 15.2-18.1 s).
    """
    from hmhs.simulate import Scenario

    return Scenario(
        initial_state=DEFAULT_INITIAL_STATE,
        switch_times=DEFAULT_SWITCH_TIMES,
        duration=float(duration),
        desired_input=DEFAULT_DESIRED_INPUT,
        disturbance="uniform",
        seed=int(seed),
    )


def run(
    params: IntersectionParams | None = None,
    scenario: Scenario | None = None,
    *,
    supervised: bool = True,
    record: bool = True,
) -> SimulationResult:
    """Simulate ``scenario`` (default :func:`default_scenario`) on this model."""
    from hmhs.simulate import simulate

    p = params_or_default(params)
    sc = default_scenario() if scenario is None else scenario
    return simulate(closed_loop(p, supervised=supervised), sc, record=record)
