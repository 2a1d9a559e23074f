"""Two-agent scenario files: the cross-field checks and the built objects (stage 2), loaded as
:class:`ScenarioModel`, a :class:`hmhs.config.scene.SceneModel` of one agent with the paper's
objects.

See ``hmhs.config`` for the format and the derivation of the Def. 10 (i) threshold bound
``LB(q)`` that :func:`accel_lower_bound` computes.
"""

from __future__ import annotations

import difflib
import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs.config.fields import (
    MAX_STEPS,
    as_tuples,
    check_interval,
    fmt_modes,
    invalid,
    run_overrides,
)
from hmhs.config.scene import SceneModel
from hmhs.config.schema import ScenarioFile
from hmhs.detection import MovingAverageThresholdRule
from hmhs.errors import ConfigError, HmhsError

# --- stage 2: cross-field checks ---------------------------------------------------------------


def _speeds(path: str, vmin: float, vmax: float) -> None:
    if vmin <= 0:
        raise invalid(
            f"{path}.vmin",
            "must be > 0 (the exact Pre of Prop. 15 needs speeds >= zeta > 0: positions strictly "
            "increase)",
            vmin,
        )
    if not vmin < vmax:
        raise invalid(f"{path}.vmax", f"must be > vmin = {vmin!r}", vmax)


def _ancestors(transitions: Mapping[tuple[str, str], str], mode: str) -> frozenset[str]:
    """Modes that can reach ``mode`` through ``R`` (``mode`` included)."""
    preds: dict[str, set[str]] = {}
    for (src, _), dst in transitions.items():
        preds.setdefault(dst, set()).add(src)
    seen = {mode}
    stack = [mode]
    while stack:
        for q in preds.get(stack.pop(), ()):
            if q not in seen:
                seen.add(q)
                stack.append(q)
    return frozenset(seen)


def _check_agents(spec: ScenarioFile) -> None:
    c, u = spec.agents.controlled, spec.agents.uncontrolled
    base = "agents.controlled"
    _speeds(base, c.vmin, c.vmax)
    if c.k1 <= 0:
        raise invalid(f"{base}.k1", "must be > 0 (the flow must be order preserving in u, Def. 22)", c.k1)
    if c.k2 < 0:
        raise invalid(f"{base}.k2", "must be >= 0", c.k2)
    if not c.u_low < c.u_high:
        raise invalid(f"{base}.u_high", f"must be > u_low = {c.u_low!r}", c.u_high)
    check_interval(f"{base}.conflict", c.conflict, "L1 < U1")
    base = "agents.uncontrolled"
    _speeds(base, u.vmin, u.vmax)
    check_interval(f"{base}.conflict", u.conflict, "L2 < U2")
    if u.d_bar <= 0:
        raise invalid(f"{base}.d_bar", "must be > 0", u.d_bar)
    if not u.modes:
        raise invalid(f"{base}.modes", "must define at least one hidden mode")
    for name in u.modes:
        if not name or name == "eps":
            raise invalid(f"{base}.modes", "mode names must be non-empty and not 'eps'", name)
    names = list(u.modes)
    seen: set[tuple[str, str]] = set()
    for i, tr in enumerate(u.transitions):
        where = f"{base}.transitions[{i}]"
        for key, mode in (("from", tr.source), ("to", tr.target)):
            if mode not in u.modes:
                raise invalid(f"{where}.{key}", f"unknown mode; modes are {names}", mode)
        if not tr.event or tr.event == "eps":
            raise invalid(f"{where}.event", "must be a non-empty event name other than 'eps'", tr.event)
        if (tr.source, tr.event) in seen:
            raise invalid(where, "duplicate (from, event): R must be a function", [tr.source, tr.event])
        seen.add((tr.source, tr.event))
    if u.initial_modes is not None:
        if not u.initial_modes:
            raise invalid(f"{base}.initial_modes", "must hold at least one mode")
        for i, mode in enumerate(u.initial_modes):
            if mode not in u.modes:
                raise invalid(f"{base}.initial_modes[{i}]", f"unknown mode; modes are {names}", mode)


def _check_estimator(spec: ScenarioFile, transitions: Mapping[tuple[str, str], str]) -> None:
    from hmhs.model import reach

    u = spec.agents.uncontrolled
    est = spec.estimator
    names = list(u.modes)
    if not est.modes:
        raise invalid("estimator.modes", "must hold at least one estimator mode")
    sets: list[frozenset[str]] = []
    for i, q in enumerate(est.modes):
        where = f"estimator.modes[{i}]"
        if not q:
            raise invalid(where, "an estimator mode must be a non-empty set of modes")
        for j, mode in enumerate(q):
            if mode not in u.modes:
                raise invalid(f"{where}[{j}]", f"unknown mode; modes are {names}", mode)
        fq = frozenset(q)
        if len(fq) != len(q):
            raise invalid(where, "lists a mode twice", list(q))
        if fq in sets:
            raise invalid(where, f"duplicates estimator mode {sets.index(fq)}", list(q))
        closure = reach(transitions, fq)
        if closure != fq:
            raise invalid(
                where,
                f"must be closed under the mode transitions (Reach = {fmt_modes(closure)}): a threshold "
                "rule cannot detect the hidden switch that leaves it (Def. 10 (i))",
                list(q),
            )
        sets.append(fq)

    def estimate(path: str, q: Sequence[str]) -> frozenset[str]:
        fq = frozenset(q)
        if fq not in sets:
            raise invalid(path, "is not one of estimator.modes", list(q))
        return fq

    rule = est.rule
    for event in rule.thresholds:
        if not event or event == "eps":
            raise invalid("estimator.rule.thresholds", "event names must be non-empty and not 'eps'", event)
    events = list(rule.thresholds)
    if not events:
        raise invalid("estimator.rule.thresholds", "must define at least one event threshold")
    seen: set[tuple[frozenset[str], str]] = set()
    d_bar = u.d_bar
    for i, tr in enumerate(est.transitions):
        where = f"estimator.transitions[{i}]"
        src = estimate(f"{where}.from", tr.source)
        dst = estimate(f"{where}.to", tr.target)
        if tr.event not in rule.thresholds:
            raise invalid(f"{where}.event", f"unknown event; events (estimator.rule.thresholds) are {events}",
                       tr.event)
        if (src, tr.event) in seen:
            raise invalid(where, "duplicate (from, event): R-hat must be a function", tr.event)
        seen.add((src, tr.event))
        allowed = reach(transitions, src)
        if not dst <= allowed:
            raise invalid(
                f"{where}.to",
                f"Def. 10 (ii) requires R-hat(q, y) within Reach(q) = {fmt_modes(allowed)}",
                list(tr.target),
            )
        theta = rule.thresholds[tr.event]
        for q in sorted(src - dst, key=names.index):
            bound = accel_lower_bound(spec, transitions, q)
            if theta > bound:
                raise invalid(
                    f"estimator.rule.thresholds.{tr.event}",
                    f"must be <= {bound!r} for {where} to be correct (Def. 10 (i)): in mode {q!r} the "
                    f"average acceleration can be as low as min(0, beta - d_bar) = {bound!r} "
                    f"(d_bar = {d_bar!r}, over {q!r} and the modes that reach it)",
                    theta,
                )
    initial = sets[0] if est.initial is None else estimate("estimator.initial", est.initial)
    q0 = frozenset(u.initial_modes) if u.initial_modes is not None else frozenset(u.modes)
    if not q0 <= initial:
        raise invalid(
            "estimator.initial",
            f"must contain the initial modes {fmt_modes([m for m in names if m in q0])} "
            "(Def. 10 (i) at t = 0)",
            list(initial),
        )
    if rule.window <= 0:
        raise invalid("estimator.rule.window", "must be > 0 (a zero-length window measures nothing)",
                   rule.window)
    dt = spec.supervisor.dt
    steps = tolerances.steps_of(rule.window, dt) if dt > 0 else None
    if steps is None:
        raise invalid("estimator.rule.window", f"must be a positive multiple of supervisor.dt = {dt!r}",
                   rule.window)
    if steps > MAX_STEPS:
        raise invalid("estimator.rule.window", f"must span at most {MAX_STEPS} steps of supervisor.dt",
                   rule.window)


def accel_lower_bound(spec: ScenarioFile, transitions: Mapping[tuple[str, str], str], mode: str) -> float:
    """``LB(q) = min(0, min over Anc(q) ∪ {q} of β − d̄)`` (module docstring)."""
    u = spec.agents.uncontrolled
    return min(0.0, min(u.modes[m].beta for m in _ancestors(transitions, mode)) - u.d_bar)


def _check_run(spec: ScenarioFile, transitions: Mapping[tuple[str, str], str]) -> tuple[str, ...]:
    c, u = spec.agents.controlled, spec.agents.uncontrolled
    names = list(u.modes)
    if spec.supervisor.dt <= 0:
        raise invalid("supervisor.dt", "must be > 0", spec.supervisor.dt)
    dt = spec.supervisor.dt
    drv = spec.drivers.controlled
    if (drv.desired_input is None) == (drv.schedule is None):
        raise invalid("drivers.controlled", "must set exactly one of desired_input or schedule")
    inputs = [drv.desired_input] if drv.schedule is None else [s[1] for s in drv.schedule]
    if drv.schedule is not None:
        if not drv.schedule:
            raise invalid("drivers.controlled.schedule", "must hold at least one [time, input] pair")
        times = [s[0] for s in drv.schedule]
        if times[0] != 0:
            raise invalid("drivers.controlled.schedule[0]", "must start at time 0", list(drv.schedule[0]))
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise invalid(f"drivers.controlled.schedule[{i}]", "times must be increasing", times[i])
    for i, value in enumerate(inputs):
        if not c.u_low <= value <= c.u_high:
            where = "drivers.controlled.desired_input" if drv.schedule is None else \
                f"drivers.controlled.schedule[{i}]"
            raise invalid(where, f"input must lie in [u_low, u_high] = [{c.u_low}, {c.u_high}]", value)

    hid = spec.drivers.uncontrolled
    base = "drivers.uncontrolled"
    if hid.mode_sequence is None:
        seq = _default_sequence(names, transitions, u.initial_modes)
    else:
        seq = hid.mode_sequence
        if not seq:
            raise invalid(f"{base}.mode_sequence", "must hold at least one mode")
        for i, mode in enumerate(seq):
            if mode not in u.modes:
                raise invalid(f"{base}.mode_sequence[{i}]", f"unknown mode; modes are {names}", mode)
        for i in range(1, len(seq)):
            if not any(src == seq[i - 1] and dst == seq[i] for (src, _), dst in transitions.items()):
                raise invalid(
                    f"{base}.mode_sequence[{i}]",
                    f"no transition from {seq[i - 1]!r} to {seq[i]!r} in agents.uncontrolled.transitions",
                    seq[i],
                )
    q0 = set(u.initial_modes) if u.initial_modes is not None else set(names)
    if seq[0] not in q0:
        raise invalid(f"{base}.mode_sequence[0]", f"must be an initial mode {sorted(q0)}", seq[0])
    sw = hid.switch_times
    if len(sw) != len(seq) - 1:
        raise invalid(
            f"{base}.switch_times",
            f"must hold one time per switch of the mode sequence ({len(seq) - 1}; inf = never)",
            list(sw),
        )
    for i, t in enumerate(sw):
        if t < 0 or (i and t < sw[i - 1]):
            raise invalid(f"{base}.switch_times[{i}]", "must be >= 0 and nondecreasing", t)
    _check_disturbance(f"{base}.disturbance", hid.disturbance, u.d_bar)

    run = spec.run
    if run.duration < dt:
        raise invalid("run.duration", f"must be >= supervisor.dt = {dt!r}", run.duration)
    if run.duration / dt > MAX_STEPS:
        raise invalid("run.duration", f"must span at most {MAX_STEPS} steps of supervisor.dt", run.duration)
    _check_state("run.initial_state", run.initial_state, spec)
    if run.seed < 0:
        raise invalid("run.seed", "must be >= 0", run.seed)
    _check_campaign(spec)
    return tuple(seq)


def _check_campaign(spec: ScenarioFile) -> None:
    """``[campaign]`` against ``hmhs.campaign`` (CampaignSpec / EpisodeDistribution checks)."""
    import dataclasses

    camp = spec.campaign
    for name in ("episodes", "chunk_size"):
        if getattr(camp, name) < 1:
            raise invalid(f"campaign.{name}", "must be >= 1", getattr(camp, name))
    if camp.seed < 0:
        raise invalid("campaign.seed", "must be >= 0", camp.seed)
    if camp.duration is not None and camp.duration < spec.supervisor.dt:
        raise invalid("campaign.duration", f"must be >= supervisor.dt = {spec.supervisor.dt!r}",
                      camp.duration)
    if camp.duration is not None and camp.duration / spec.supervisor.dt > MAX_STEPS:
        raise invalid("campaign.duration", f"must span at most {MAX_STEPS} steps of supervisor.dt",
                   camp.duration)
    if camp.disturbance_scale <= 0:
        raise invalid("campaign.disturbance_scale", "must be > 0", camp.disturbance_scale)
    try:
        from hmhs.campaign.core import check_supervisors
        from hmhs.campaign.episodes import EpisodeDistribution
    except ImportError:  # pragma: no cover - the campaign module is optional for scenario files
        return
    try:
        check_supervisors(camp.supervisors)
    except HmhsError as exc:
        raise ConfigError(f"campaign.{' '.join(str(exc).split())}") from None
    allowed = [f.name for f in dataclasses.fields(EpisodeDistribution)]
    for key in camp.distribution:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; allowed: {allowed}"
            raise invalid(f"campaign.distribution.{key}", "unknown key" + hint)
    try:
        EpisodeDistribution(**as_tuples(camp.distribution))
    except HmhsError as exc:
        raise ConfigError(f"campaign.distribution.{' '.join(str(exc).split())}") from None
    except (TypeError, ValueError, AttributeError) as exc:  # a value of a shape the class rejects untyped
        raise invalid("campaign.distribution", f"invalid value ({type(exc).__name__}: {exc})") from None


def _check_disturbance(path: str, value: str | float, d_bar: float) -> None:
    if not isinstance(value, str) and abs(value) > d_bar:
        raise invalid(path, f"must lie in [-d_bar, d_bar] = [{-d_bar}, {d_bar}]", value)


def _check_state(path: str, x: Sequence[float], spec: ScenarioFile) -> None:
    for i, agent in ((1, spec.agents.controlled), (3, spec.agents.uncontrolled)):
        if not agent.vmin <= x[i] <= agent.vmax:
            which = "controlled" if i == 1 else "uncontrolled"
            raise invalid(
                f"{path}[{i}]",
                f"speed must lie in [vmin, vmax] = [{agent.vmin}, {agent.vmax}] of agents.{which}",
                x[i],
            )


def _default_sequence(
    names: list[str], transitions: Mapping[tuple[str, str], str], initial: Sequence[str] | None
) -> tuple[str, ...]:
    """The chain of modes from the first initial mode while each mode has one successor."""
    start = names[0] if initial is None else next(m for m in names if m in initial)
    seq = [start]
    while True:
        succ = sorted({dst for (src, _), dst in transitions.items() if src == seq[-1] and dst != src},
                      key=names.index)
        if not succ:
            return tuple(seq)
        if len(succ) > 1 or succ[0] in seq:
            raise invalid(
                "drivers.uncontrolled.mode_sequence",
                f"is required: the modes do not form a simple chain from {start!r}",
            )
        seq.append(succ[0])



# --- the built scenario --------------------------------------------------------------------------


@dataclass(frozen=True)
class ScenarioModel(SceneModel):
    """A two-agent file as a :class:`SceneModel` of one agent, with the paper's objects.

    Everything a scene model has (``scene``, ``name``, ``dt``, ``measurement``,
    ``campaign_spec``, ...) means the same here; the scene's agent is the uncontrolled vehicle.
    This subclass adds what Sec. IV-B / VIII builds from the file and what ``hmhs check`` and
    ``hmhs run --config`` of such a file report: the game of Def. 22, the hidden mode system,
    the estimator and its detection rule, the order supervisor, the capture sets and the
    two-vehicle closed loop (``hmhs.simulate.TwoVehicleLoop``) that :meth:`closed_loop` and
    :meth:`scenario` give.

    Parameters
    ----------
    spec : ScenarioFile
        The validated file.
    source : str or None
        Where it came from (file path).
    game : TwoAgentGame
        Def. 22 / Prop. 15 (``hmhs.pre.order``).
    system : HiddenModeSystem
        H of Def. 1-4: the hidden modes, ``x = (p1, v1, p2, v2)``, ``Bad`` = the conflict box.
    estimator : Estimator
        Validated against Def. 10 on ``system``.
    mode_sequence : tuple of str
        The hidden driver's modes in a run (``drivers.uncontrolled``).

    Examples
    --------
    >>> from hmhs import config
    >>> model = config.load(config.example_path("crossing"))
    >>> isinstance(model, config.SceneModel), model.mode_sequence
    (True, ('hurry', 'walk', 'hesitate'))
    >>> s = model.scene                 # the file as a scene of one agent
    >>> s.n_agents, s.agents[0].name, [m.name for m in s.agents[0].modes]
    (1, 'pedestrian', ['hurry', 'walk', 'hesitate'])
    """

    game: Any
    system: Any
    estimator: Any
    mode_sequence: tuple[str, ...]

    @property
    def dt(self) -> float:
        """``supervisor.dt``: the sampling step of the supervisor and the estimator (s)."""
        return self.spec.supervisor.dt

    @property
    def agent_names(self) -> tuple[str, str]:
        """Display names of the controlled and the uncontrolled agent (figures)."""
        return (self.spec.agents.controlled.name, self.spec.agents.uncontrolled.name)

    @property
    def beta(self) -> dict[str, float]:
        """Nominal acceleration ``βq`` per hidden mode."""
        return {q: m.beta for q, m in self.spec.agents.uncontrolled.modes.items()}

    @property
    def d_bar(self) -> float:
        """The disturbance bound ``d̄`` of the uncontrolled agent (eq. (2))."""
        return self.spec.agents.uncontrolled.d_bar

    def accel_bounds(self, modes: frozenset[str] | set[str]) -> tuple[float, float]:
        """``(min βq − d̄, max βq + d̄)`` over ``modes`` (as ``intersection.accel_bounds``)."""
        modes = frozenset(modes)
        if not modes or not modes <= set(self.beta):
            raise invalid("modes", f"must be a non-empty subset of {list(self.beta)}", sorted(modes))
        betas = [self.beta[q] for q in modes]
        return (min(betas) - self.d_bar, max(betas) + self.d_bar)

    def rule(self, speed_error: float = 0.0) -> MovingAverageThresholdRule:
        """A fresh detection rule (``estimator.rule``); thresholds lowered by ``2 ē_v / T`` for
        speed readings with errors up to ``speed_error`` (docs/noise.md)."""
        r = self.spec.estimator.rule
        return MovingAverageThresholdRule(
            r.window,
            self.dt,
            [(self.estimator.event_index(e), t) for e, t in r.thresholds.items()],
            self.game.agent2.vmax,
            speed_error=speed_error,
        )

    def pre_operator(self) -> Callable:
        """``Pre(q̄, Bad)`` of Prop. 15 for a set of modes (``order_pre_operator``)."""
        from hmhs.pre.order import order_pre_operator

        return order_pre_operator(self.game, self.accel_bounds)

    def capture_sets(self) -> Mapping[frozenset[str], Any]:
        """``Ĉ_q̂ = Pre(Reach(q̂), Bad)`` for every estimator mode (Lemma 1 + Prop. 15)."""
        from hmhs.capture import capture_sets

        return capture_sets(
            self.estimator, self.system.unsafe, self.pre_operator(), method="lemma1", system=self.system
        )

    def supervisor(self) -> Any:
        """``OrderSupervisor`` (eq. (3)-(4)) with the acceleration bounds of ``Reach(q̂)``."""
        from hmhs.supervisor.order import OrderSupervisor

        bounds = {q: self.accel_bounds(self.system.reach(q)) for q in self.estimator.modes}
        return OrderSupervisor(self.game, bounds, self.dt)

    @property
    def estimate_names(self) -> tuple[str, ...]:
        """Display names of the estimates (file order; modes sorted: ``hmhs.capture.describe_estimate``)."""
        from hmhs.capture import describe_estimate

        return tuple(describe_estimate(q) for q in self.spec.estimator.modes)

    def closed_loop(self, *, supervised: bool | None = None) -> Any:
        """The ``TwoVehicleLoop`` of ``hmhs.simulate`` (supervisor per ``run.supervised``); with a
        ``[measurement]`` table the supervised loop senses through it (``TwoVehicleLoop.measurement``;
        the rule's thresholds allow for the speed error unless ``ignore_errors``)."""
        from hmhs.simulate import TwoVehicleLoop

        sup = self.spec.run.supervised if supervised is None else bool(supervised)
        setting = self.measurement if sup else None
        ev = float(setting.model.errors(2)[1][1]) if setting is not None and setting.robust else 0.0
        return TwoVehicleLoop(
            agent1=self.game.agent1,
            agent2=self.game.agent2,
            conflict1=self.game.conflict1,
            conflict2=self.game.conflict2,
            u_bounds=(self.game.u_low, self.game.u_high),
            modes=self.mode_sequence,
            beta=tuple(self.beta[q] for q in self.mode_sequence),
            d_bar=self.d_bar,
            dt=self.dt,
            estimator=self.estimator,
            rule_factory=(lambda: self.rule(speed_error=ev)) if ev else self.rule,
            supervisor=self.supervisor() if sup else None,
            capture=self.capture_sets(),
            estimate_names=self.estimate_names,
            measurement=setting,
        )

    def scenario(self, *, duration: float | None = None, seed: int | None = None) -> Any:
        """The ``hmhs.simulate.Scenario`` of ``[run]`` and ``[drivers]`` (overrides optional).

        Examples
        --------
        >>> from hmhs import config
        >>> sc = config.load(config.example_path("intersection")).scenario(duration=5.0)
        >>> type(sc).__name__, sc.duration
        ('Scenario', 5.0)
        """
        from hmhs.simulate import Scenario

        run_overrides(duration, seed, self.dt, "supervisor.dt", MAX_STEPS)
        run = self.spec.run
        drv = self.spec.drivers
        desired: Any = drv.controlled.desired_input
        if drv.controlled.schedule is not None:
            desired = _schedule_policy(drv.controlled.schedule)
        return Scenario(
            initial_state=run.initial_state,
            switch_times=drv.uncontrolled.switch_times,
            duration=float(run.duration if duration is None else duration),
            desired_input=desired,
            disturbance=drv.uncontrolled.disturbance,
            seed=int(run.seed if seed is None else seed),
        )

    def run(
        self,
        *,
        duration: float | None = None,
        seed: int | None = None,
        supervised: bool | None = None,
        record: bool = True,
    ) -> Any:
        """Simulate the file's run (``hmhs.simulate.simulate``)."""
        from hmhs.simulate import simulate

        return simulate(
            self.closed_loop(supervised=supervised),
            self.scenario(duration=duration, seed=seed),
            record=record,
        )

    @functools.cached_property
    def scene(self) -> Any:
        """The file as an ``hmhs.scene.Scene`` of one agent: the model every command, campaign
        and falsifier consumes (built on first use).

        The ego is the controlled vehicle (eq. (1)); the agent is the hidden driver with the
        file's modes, transitions ``R``, initial modes, estimator (Def. 10) and moving-average
        thresholds (the scene's own rule, so that measurement errors lower its thresholds as for
        every scene, docs/noise.md); Prop. 15 is the plan family; a ``[measurement]`` table gives
        the scene's measurement model and envelope.
        """
        from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

        c, u = self.spec.agents.controlled, self.spec.agents.uncontrolled
        est, rule = self.estimator, self.spec.estimator.rule
        setting = self.measurement
        agent = Agent(
            name=u.name, dynamics=self.game.agent2,
            modes=tuple(Mode(q, self.beta[q]) for q in u.modes), d_bar=self.d_bar,
            zones=(ConflictZone(ego=tuple(c.conflict), agent=tuple(u.conflict)),),
            transitions=tuple((t.source, t.event, t.target) for t in u.transitions),
            initial_modes=frozenset(u.modes if u.initial_modes is None else u.initial_modes),
            estimator=EstimatorSpec(modes=est.modes, events=est.events, transitions=est.transitions,
                                    initial=est.initial, names=self.estimate_names),
            detection=MovingAverageDetection(dict(rule.thresholds)),
            envelope=None if setting is None else setting.envelope,
        )
        return Scene(ego=self.game.agent1, u_bounds=(c.u_low, c.u_high), agents=(agent,), dt=self.dt,
                     window=rule.window, family="constant", name=self.name,
                     measurement=None if setting is None else setting.model)

    def campaign_model(self) -> Any:
        """The file as a campaign scene of one agent (``hmhs.campaign.core.CampaignScene``).

        The scene's agent is the hidden driver with its whole chain of modes (a campaign draws the
        mode sequence; Sec. VIII's a -> c -> b has three), the file's estimator and moving-average
        thresholds; the ego is the controlled vehicle; Prop. 15 is the plan family. Its
        initial-state boxes are ``[campaign.distribution]``'s ``p1, v1`` (controlled vehicle) and
        ``p2, v2``.

        Raises
        ------
        ConfigError
            Naming the field: modes that do not form a chain of three, speed boxes outside
            ``[vmin, vmax]``, or a positive ``initial_mode_weights`` entry for a mode outside
            ``agents.uncontrolled.initial_modes``.
        """
        from hmhs.campaign.core import CampaignScene
        from hmhs.campaign.episodes import EpisodeDistribution

        c, u = self.spec.agents.controlled, self.spec.agents.uncontrolled
        names = list(u.modes)
        transitions = {(t.source, t.event): t.target for t in u.transitions}
        try:
            chain = _default_sequence(names, transitions, u.initial_modes)
        except ConfigError:
            chain = ()
        if len(chain) != 3:
            raise invalid("agents.uncontrolled.modes", "must form a chain of 3 modes (q0 -> q1 -> q2) "
                          "for a campaign", names)
        try:
            dist = EpisodeDistribution(**as_tuples(self.spec.campaign.distribution))
        except (HmhsError, TypeError, ValueError) as exc:
            raise ConfigError(f"campaign.distribution: {' '.join(str(exc).split())}") from None
        for key, box, agent in (("v1", dist.v1, c), ("v2", dist.v2, u)):
            if box[0] < agent.vmin or box[1] > agent.vmax:
                raise invalid(f"campaign.distribution.{key}",
                              f"must lie in [vmin, vmax] = [{agent.vmin}, {agent.vmax}]", list(box))
        q0 = set(names) if u.initial_modes is None else set(u.initial_modes)
        for q, w in zip(chain, dist.initial_mode_weights, strict=True):
            if w > 0 and q not in q0:
                raise invalid("campaign.distribution.initial_mode_weights",
                              f"must be 0 for mode {q!r}: it is not in agents.uncontrolled.initial_modes",
                              list(dist.initial_mode_weights))
        if list(chain) != names:
            raise invalid("agents.uncontrolled.modes", f"must list the chain's modes in its order "
                          f"{list(chain)} for a campaign (it draws them in that order)", names)
        return CampaignScene(self.scene, positions=(dist.p1, dist.p2), speeds=(dist.v1, dist.v2))


def _schedule_policy(schedule: Sequence[tuple[float, float]]) -> Callable[[float, np.ndarray], np.ndarray]:
    """Piecewise-constant desired input: ``schedule[i][1]`` from time ``schedule[i][0]`` on."""
    times = np.array([s[0] for s in schedule])
    values = np.array([s[1] for s in schedule])

    def policy(t: float, states: np.ndarray) -> np.ndarray:
        # a change at time t_i takes effect at the first sample at or after it (guard band)
        k = np.searchsorted(times, t + tolerances.guard(t), side="right") - 1
        return np.full(states.shape[0], values[max(k, 0)])

    return policy


def build(spec: ScenarioFile, source: str | None = None) -> ScenarioModel:
    """Check the cross-field constraints of ``spec`` and build its objects (stage 2 of 2).

    Raises
    ------
    ConfigError
        The dotted field path and the violated constraint, one line.
    """
    from hmhs.estimator import Estimator
    from hmhs.model import HiddenModeSystem
    from hmhs.pre.order import LongitudinalDynamics, TwoAgentGame, two_agent_vector_field
    from hmhs.sets import Box

    if not isinstance(spec, ScenarioFile):
        raise invalid("spec", "must be a ScenarioFile (use hmhs.config.parse)", type(spec).__name__)
    _check_agents(spec)
    c, u = spec.agents.controlled, spec.agents.uncontrolled
    transitions = {(t.source, t.event): t.target for t in u.transitions}
    if spec.supervisor.dt <= 0:
        raise invalid("supervisor.dt", "must be > 0", spec.supervisor.dt)
    _check_estimator(spec, transitions)
    if spec.measurement is not None and spec.measurement.envelope is not None:
        lo, hi = spec.measurement.envelope
        if not lo < hi:
            raise invalid("measurement.envelope", "must satisfy low < high", [lo, hi])
    seq = _check_run(spec, transitions)

    section = "agents"
    try:
        agent1 = LongitudinalDynamics(c.vmin, c.vmax, k1=c.k1, k2=c.k2, k3=c.k3)
        agent2 = LongitudinalDynamics(u.vmin, u.vmax, k1=1.0, k2=0.0, k3=0.0)
        game = TwoAgentGame(agent1, c.u_low, c.u_high, c.conflict, agent2, u.conflict)
        events = tuple(dict.fromkeys(t.event for t in u.transitions))
        system = HiddenModeSystem(
            modes=tuple(u.modes),
            events=events,
            transitions=transitions,
            dynamics={q: two_agent_vector_field(agent1, agent2, m.beta) for q, m in u.modes.items()},
            state_dim=4,
            control_set=Box([c.u_low], [c.u_high]),
            disturbance_set=Box([-u.d_bar], [u.d_bar]),
            unsafe=game.unsafe,
            initial_modes=u.initial_modes,
            state_names=("p1", "v1", "p2", "v2"),
        )
        section = "estimator"
        est = spec.estimator
        estimator = Estimator(
            modes=[frozenset(q) for q in est.modes],
            events=tuple(est.rule.thresholds),
            transitions={(frozenset(t.source), t.event): frozenset(t.target) for t in est.transitions},
            initial=None if est.initial is None else frozenset(est.initial),
            system=system,
        )
    except ConfigError:
        raise
    except HmhsError as exc:  # a constraint not pre-checked above: keep the section in the path
        raise ConfigError(f"{section}: {' '.join(str(exc).split())}") from None
    model = ScenarioModel(spec, source, game, system, estimator, seq)
    model.measurement  # noqa: B018 -- validates [measurement] (delays against dt) now
    return model

