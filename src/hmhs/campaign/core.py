"""Supervisor variants and the per-episode measurements of a campaign.

Five ways of running the intersection closed loop (``hmhs.simulate``) on the same episodes:

- ``none``: the driver alone (u = u_d);
- ``unaware``: the supervisor of eq. (3)-(4) with the estimate fixed at Q = {a,b,c} (Ĉ_Q);
- ``estimator``: the paper's estimator (Sec. VIII, moving-average events);
- ``set-membership``: the same estimator driven by the exact information-state update of Def. 7
  (``hmhs.set_membership.SetMembershipRule``);
- ``oracle``: the true mode q is known; the supervisor uses Ĉ_{Reach(q)} (the mode can still switch
  later, so Reach(q), not {q}, is what the supervisor must guard against, Lemma 1).

Supervisors of optional extras (:data:`PLUGIN_SUPERVISORS`) run on the same episodes when named
(``"all"`` stays the five above): ``rss``, Responsibility-Sensitive Safety's proper response
(``hmhs[rss]``, :mod:`hmhs.integrations.rss`), without estimation (it knows no intent).

Every variant runs the one closed loop, ``hmhs.simulate.simulate_scene`` (the two-vehicle
intersection as the paper's scene with one agent). A :class:`SceneProbe` wraps the decider of
the loop (``SceneLoop.wrap``). ``simulate_scene`` asks for the disturbance of a step
(``(t, x, mode)``: the probe learns the true modes of the step) before it asks for the input,
so the probe sees at each step the true modes, the estimate the supervisor uses, the state, u_d
and the applied u. From these it measures, per episode: steps where a true mode is outside the
estimate (Def. 10 (i)), the summed estimate size, the first time the estimate is a singleton,
Σ|u − u_d|, and the first sample at which the controlled vehicle has left its conflict zones.
Collisions (exact, between samples), minimum separation and override counts come from
``hmhs.simulate.SceneResult``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from hmhs.campaign.episodes import checked_pair
from hmhs.errors import ConfigError, EstimatorError, did_you_mean, field_error

SUPERVISORS: tuple[str, ...] = ("none", "unaware", "estimator", "set-membership", "oracle")
ESTIMATING: tuple[str, ...] = ("estimator", "set-membership", "oracle")
#: Supervisors from optional extras: name -> ``"module:function"``; ``function(scene)`` returns a
#: decider with ``decide_batch(estimate_index, states, u_desired)``. Resolved by name only when
#: the supervisor runs, so the core imports no integration (and runs without the extra).
PLUGIN_SUPERVISORS: dict[str, str] = {"rss": "hmhs.integrations.rss.supervisor:scene_decider"}


def plugin_decider(name: str, scene: Any) -> Any:
    """The decider of the plugin supervisor ``name`` for ``scene`` (:data:`PLUGIN_SUPERVISORS`).

    Raises
    ------
    ConfigError
        The extra that provides it is not installed (one line naming the extra).
    """
    return plugin_builder(name)(scene)


def plugin_builder(name: str) -> Any:
    """Import the builder of the plugin supervisor ``name`` (a ``ConfigError`` naming the extra
    when it is not installed: :func:`check_supervisors` calls it before any work)."""
    import importlib

    module, func = PLUGIN_SUPERVISORS[name].split(":")
    try:
        return getattr(importlib.import_module(module), func)
    except ModuleNotFoundError as exc:
        raise field_error(ConfigError, "supervisor", f"{name!r} needs the {name} extra: "
                          f"pip install 'hmhs[{name}]' ({exc})", name) from None


def check_model(params: Any) -> None:
    """A campaign's or falsifier's model: a :class:`CampaignScene`, or a two-vehicle model with
    the fields of ``hmhs.examples.intersection.IntersectionParams`` and its ``scene()``.

    Raises
    ------
    ConfigError
        Naming ``params`` when it is neither (e.g. not given).
    """
    if isinstance(params, CampaignScene):
        return
    if not (callable(getattr(params, "scene", None)) and hasattr(params, "dt") and hasattr(params, "d_bar")):
        raise field_error(ConfigError, "params",
                          "must be the model to simulate: a CampaignScene or a two-vehicle model such as "
                          "hmhs.examples.intersection.IntersectionParams()", type(params).__name__)


def check_supervisors(names: Any) -> tuple[str, ...]:
    """Validate a supervisor selection: ``"all"``, one name, comma-separated names or a sequence.

    ``ignore:<agent>`` (scenes: the supervisor ignores that agent, a negative control) is
    accepted here and checked against the scene by :func:`check_scene_supervisors`.
    """
    if isinstance(names, str):
        names = SUPERVISORS if names == "all" else tuple(n.strip() for n in names.split(","))
    out = tuple(names)
    if not out:
        raise field_error(ConfigError, "supervisor", f"must name at least one of {list(SUPERVISORS)}")
    for name in out:
        if name not in SUPERVISORS and name not in PLUGIN_SUPERVISORS and not (
                isinstance(name, str) and name.startswith("ignore:") and len(name) > len("ignore:")):
            raise field_error(ConfigError, "supervisor",
                              f"must be 'all' or one of {list(SUPERVISORS) + list(PLUGIN_SUPERVISORS)} "
                              "(scenes: or ignore:<agent>)"
                              f"{did_you_mean(name, (*SUPERVISORS, *PLUGIN_SUPERVISORS, 'all'))}", name)
    if len(set(out)) != len(out):
        raise field_error(ConfigError, "supervisor", "names must be unique", list(out))
    for name in out:
        if name in PLUGIN_SUPERVISORS:
            plugin_builder(name)  # its extra is installed: fail here, not in a worker
    known = SUPERVISORS + tuple(PLUGIN_SUPERVISORS)
    return tuple(s for s in known if s in out) + tuple(s for s in out if s not in known)


@dataclasses.dataclass(frozen=True)
class ModelContext:
    """What a campaign of the two-vehicle intersection builds once per process: the paper's scene
    (:func:`hmhs.examples.paper_scene.paper_intersection`, N = 1) and its tables, run by the one
    closed loop (:func:`run_scene_variant`)."""

    params: Any  # IntersectionParams
    scene: SceneContext
    capture_initial: Any  # Ĉ of Reach(q̄o)


@functools.lru_cache(maxsize=8)
def model_context(params: Any) -> Any:
    """Build (and cache per process) what the campaign needs for ``params``
    (``IntersectionParams``: a :class:`ModelContext`; :class:`CampaignScene`: a
    :class:`SceneContext`)."""
    if isinstance(params, CampaignScene):
        return scene_context(params)
    # a two-vehicle model (IntersectionParams) brings its own scene of one agent: the campaign
    # needs its fields (L1 ... window) and its scene(), not the module that defines it
    ctx = scene_context(CampaignScene(params.scene()))
    return ModelContext(params=params, scene=ctx, capture_initial=ctx.capture_initial)


def run_variant(
    name: str,
    ctx: Any,
    initial_state: np.ndarray,
    switch_times: Any,
    disturbance: np.ndarray,
    desired: Any,
    duration: float,
    *,
    disturbance_bound: float | None = None,
    seed: int = 0,
    measurement: Any = None,
) -> dict[str, np.ndarray]:
    """Run one supervisor variant on a batch of episodes; per-episode measurements.

    Parameters
    ----------
    name : str
        One of :data:`SUPERVISORS` (scenes: also ``ignore:<agent>``).
    ctx : ModelContext or SceneContext
    initial_state : (N, 4) (scenes: (N, 2M+2))
    switch_times : (N, 2) (scenes: (N, M, 2))
    disturbance : (N, S) (scenes: (N, M, S))
        The agents' disturbance per step (the real one: may exceed the model's d̄ when
        ``disturbance_bound`` is larger).
    desired : float or callable
        The controlled driver's desired input (``SceneScenario.desired_input``).
    duration : float
        Simulated time; S = round(duration / dt).
    disturbance_bound : float, optional
        Real bound of |d| (default: the model's d̄). The supervisor and the estimators always
        assume the model's d̄.
    seed : int
        Recorded in the simulation result.
    measurement : hmhs.measurement.ErrorSetting, optional
        Noisy, delayed sensing (``hmhs.supervisor.robust.SceneMeasuredController``; docs/noise.md).

    Returns
    -------
    dict of (N,) arrays
        collision, min_separation, overrides, abs_du, clear_time, violations, size_sum,
        singleton_time, b_time (time the true mode became b), inconsistent (set-membership only),
        initial_infeasible (measurement errors: the first box admits no input).
    """
    if isinstance(ctx, ModelContext):  # the paper's scene: one agent
        if name not in SUPERVISORS and name not in PLUGIN_SUPERVISORS:
            raise field_error(ConfigError, "supervisor",
                              f"must be one of {list(SUPERVISORS) + list(PLUGIN_SUPERVISORS)}", name)
        return run_scene_variant(
            name, ctx.scene, initial_state, np.asarray(switch_times)[:, None, :],
            np.asarray(disturbance)[:, None, :], desired, duration, seed=seed,
            disturbance_bound=disturbance_bound, measurement=measurement)
    return run_scene_variant(name, ctx, initial_state, switch_times, disturbance, desired,
                             duration, seed=seed, disturbance_bound=disturbance_bound,
                             measurement=measurement)


def _variant_result(res: Any, probe: Any, clear: np.ndarray, b_time: np.ndarray,
                    inconsistent: np.ndarray, infeasible: np.ndarray) -> dict[str, np.ndarray]:
    """The per-episode arrays of :func:`run_variant` from a simulation result and its probe."""
    return {
        "collision": res.collision.copy(),
        "min_separation": res.min_separation.copy(),
        "overrides": res.overrides.copy(),
        "abs_du": probe.abs_du,
        "clear_time": clear,
        "violations": probe.violations,
        "size_sum": probe.size_sum,
        "singleton_time": probe.singleton_time,
        "b_time": b_time,
        "inconsistent": np.asarray(inconsistent, dtype=bool).copy(),
        "initial_infeasible": infeasible,
    }


def assert_correct(name: str, out: dict[str, np.ndarray], where: str) -> None:
    """Raise ``EstimatorError`` if the true mode left the estimate at some step (Def. 10 (i))."""
    bad = np.flatnonzero(out["violations"] > 0)
    if bad.size and name != "none":
        raise field_error(
            EstimatorError, f"{where} supervisor {name!r}",
            "Def. 10 (i): the true mode must be in the estimate at every step; violated in episode",
            int(bad[0]),
        )


# --- scenes: N agents (hmhs.scene.Scene) ---------------------------------------------------------


def _pairs(name: str, value: Any, count: int) -> tuple[tuple[float, float], ...]:
    if value is None or len(value) != count:
        raise field_error(ConfigError, name, f"must hold {count} ranges (one per vehicle, ego first)",
                          value)
    return tuple(checked_pair(f"{name}[{j}]", v) for j, v in enumerate(value))


@dataclasses.dataclass(frozen=True)
class CampaignScene:
    """A scene as the model of a campaign (``CampaignSpec(params=CampaignScene(scene))``).

    Parameters
    ----------
    scene : hmhs.scene.Scene
        The model every supervisor and estimator assumes (and the plant: a real disturbance
        beyond d̄ would make the scene's own threshold check refuse it, so scenes take
        ``disturbance_scale = 1``; the scene's negative control is a supervisor that ignores
        an agent, ``ignore:<name>``).
    positions, speeds : sequence of (low, high), one per vehicle (ego first), optional
        Boxes of the initial states (rejection-sampled outside the capture set of the initial
        joint estimate). Default: for a one-agent scene the ``EpisodeDistribution`` boxes
        p1, v1, p2, v2 (the two-vehicle campaign's); otherwise given explicitly.
    """

    scene: Any
    positions: tuple[tuple[float, float], ...] | None = None
    speeds: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        from hmhs.scene import Scene

        if not isinstance(self.scene, Scene):
            raise field_error(ConfigError, "scene", "must be a hmhs.scene.Scene", type(self.scene).__name__)
        count = self.scene.n_agents + 1
        for name in ("positions", "speeds"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _pairs(name, v, count))
        if (self.positions is None) != (self.speeds is None):
            raise field_error(ConfigError, "positions", "and speeds must be given together")
        if self.positions is None and count != 2:
            raise field_error(ConfigError, "positions", f"must be given for a scene of {count - 1} agents")
        dyns = [self.scene.ego] + [a.dynamics for a in self.scene.agents]
        for j, (lo, hi) in enumerate(self.speeds or ()):
            if lo < dyns[j].vmin or hi > dyns[j].vmax:
                raise field_error(ConfigError, f"speeds[{j}]",
                                  f"must lie in [vmin, vmax] = [{dyns[j].vmin}, {dyns[j].vmax}]", (lo, hi))
        for a in self.scene.agents:
            if len(a.modes) != 3:
                raise field_error(ConfigError, f"scene.agents[{a.name!r}].modes",
                                  "must be a chain of 3 modes for campaigns (a -> c -> b)",
                                  len(a.modes))

    @property
    def dt(self) -> float:
        return float(self.scene.dt)

    @property
    def d_bar(self) -> np.ndarray:
        """Per-agent disturbance bounds, shape (N, 1) (broadcasts over the (n, N, S) profiles)."""
        return np.array([[a.d_bar] for a in self.scene.agents], dtype=float)

    @property
    def u_low(self) -> float:
        return float(self.scene.u_bounds[0])

    @property
    def u_high(self) -> float:
        return float(self.scene.u_bounds[1])

    def boxes(self, dist: Any) -> np.ndarray:
        """Initial-state boxes (2N+2, 2), ego first (see the class docstring)."""
        if self.positions is None:
            return np.array([dist.p1, dist.v1, dist.p2, dist.v2], dtype=float)
        rows = []
        for p, v in zip(self.positions, self.speeds, strict=True):
            rows += [p, v]
        return np.array(rows, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (metrics.json ``campaign.params``)."""
        s = self.scene
        return {
            "scene": s.name, "dt": s.dt, "window": s.window, "u_bounds": list(s.u_bounds),
            "plan_family": s.plan_family,
            "agents": [{"name": a.name, "d_bar": a.d_bar, "beta": dict(a.beta),
                        "zones": [{"ego": list(z.ego), "agent": list(z.agent)} for z in a.zones]}
                       for a in s.agents],
            "positions": None if self.positions is None else [list(p) for p in self.positions],
            "speeds": None if self.speeds is None else [list(v) for v in self.speeds],
        }


@dataclasses.dataclass(frozen=True)
class SceneContext:
    """What a scene campaign builds once per process (capture set, lookup tables per agent)."""

    params: CampaignScene
    scene: Any
    capture_initial: Any
    member: tuple[np.ndarray, ...]  # per agent (M_i, K_i): chain mode k in estimate j
    sizes: tuple[np.ndarray, ...]  # per agent (M_i,)
    oracle_index: tuple[np.ndarray, ...]  # per agent (K_i,): estimate index of Reach(mode k)
    clear_position: float  # the ego has left every conflict zone past this position


def scene_context(params: CampaignScene) -> SceneContext:
    scene = params.scene
    member, sizes, oracle = [], [], []
    for a, est, sys_ in zip(scene.agents, scene.estimators, scene.systems, strict=True):
        member.append(np.array([[q in e for q in a.mode_names] for e in est.modes], dtype=bool))
        sizes.append(np.array([len(e) for e in est.modes], dtype=np.int64))
        index = {e: j for j, e in enumerate(est.modes)}
        oracle.append(np.array([index[sys_.reach({q})] for q in a.mode_names], dtype=np.int64))
    return SceneContext(
        params=params, scene=scene, capture_initial=scene.capture_set(scene.initial_estimate),
        member=tuple(member), sizes=tuple(sizes), oracle_index=tuple(oracle),
        clear_position=max(z.ego[1] for _, z in scene.zones),
    )


def scene_supervisors(scene: Any) -> tuple[str, ...]:
    """Supervisor names of a scene campaign: :data:`SUPERVISORS`, :data:`PLUGIN_SUPERVISORS` and
    ``ignore:<agent>``."""
    return SUPERVISORS + tuple(PLUGIN_SUPERVISORS) + tuple(f"ignore:{a.name}" for a in scene.agents)


def check_scene_supervisors(names: Any, scene: Any) -> tuple[str, ...]:
    """Validate a selection for a scene: ``"all"`` (:data:`SUPERVISORS`), names, ``ignore:<agent>``."""
    allowed = scene_supervisors(scene)
    out = check_supervisors(names)
    for name in out:
        if name not in allowed:
            raise field_error(ConfigError, "supervisor", f"must be 'all' or one of {list(allowed)}", name)
    return tuple(s for s in allowed if s in out)


class SceneProbe:
    """The per-step measurements of :class:`Probe` for N agents (same definitions; an estimate
    is correct when every agent's true mode is in its factor, its size is the mean over agents,
    a singleton estimate has a singleton factor for every agent, ``b_time`` is the first step
    at which every agent is in the last mode of its chain)."""

    def __init__(self, ctx: SceneContext, inner: Any, batch: int, disturbance: np.ndarray,
                 oracle: bool = False) -> None:
        self.ctx = ctx
        self.inner = inner
        self.oracle = oracle
        self.dt = float(ctx.scene.dt)
        self.n_agents = ctx.scene.n_agents
        self._d = np.ascontiguousarray(np.moveaxis(np.asarray(disturbance, dtype=float), 2, 0))  # (S, n, N)
        self._last = np.array([len(a.modes) - 1 for a in ctx.scene.agents])
        self._mode = np.zeros((batch, self.n_agents), dtype=np.int64)
        self._k_mode = -1
        self._k = 0
        self.violations = np.zeros(batch, dtype=np.int64)
        self.size_sum = np.zeros(batch, dtype=float)
        self.singleton_time = np.full(batch, np.nan)
        self.clear_time = np.full(batch, np.nan)
        self.b_time = np.full(batch, np.nan)
        self.abs_du = np.zeros(batch)

    def disturbance(self, t: float, x: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``SceneScenario.disturbance`` callable; records the true modes of the step."""
        k = round(t / self.dt)
        self._k_mode = k
        self._mode = np.asarray(mode, dtype=np.int64).reshape(-1, self.n_agents).copy()
        last = np.all(self._mode == self._last, axis=1)
        self.b_time[last & np.isnan(self.b_time)] = k * self.dt
        return self._d[k]

    def decide_batch(self, estimate_index: np.ndarray, states: np.ndarray, u_desired: np.ndarray):
        k = self._k
        if self._k_mode != k:
            raise RuntimeError("campaign probe: simulate_scene must ask for the disturbance first")
        e = np.array(estimate_index, dtype=np.int64).reshape(-1, self.n_agents)
        rows = np.arange(e.shape[0])
        single = np.ones(e.shape[0], dtype=bool)
        wrong = np.zeros(e.shape[0], dtype=bool)
        size = np.zeros(e.shape[0])
        for i in range(self.n_agents):
            if self.oracle:
                e[:, i] = self.ctx.oracle_index[i][self._mode[:, i]]
            wrong |= ~self.ctx.member[i][e[:, i], self._mode[rows, i]]
            s_i = self.ctx.sizes[i][e[:, i]]
            size += s_i
            single &= s_i == 1
        self.violations += wrong
        self.size_sum += size / self.n_agents
        t = k * self.dt
        self.singleton_time[single & np.isnan(self.singleton_time)] = t
        self.clear_time[(states[:, 0] > self.ctx.clear_position) & np.isnan(self.clear_time)] = t
        if self.inner is None:
            u = np.array(u_desired, dtype=float)
            ov = np.zeros(u.shape[0], dtype=bool)
        else:
            u, ov = self.inner.decide_batch(e, states, u_desired)
        self.abs_du += np.abs(np.asarray(u) - u_desired)
        self._k = k + 1
        return u, ov


def _scene_loop(scene: Any, name: str, probe: SceneProbe, errors: Any = None) -> Any:
    """The variant's ``SceneLoop``, its decisions measured by ``probe`` (``wrap``)."""
    if name in PLUGIN_SUPERVISORS:  # its own decider; the estimates stay at their initial values
        decider = plugin_decider(name, scene)

        def plug(_: Any) -> SceneProbe:
            probe.inner = decider
            return probe

        return scene.closed_loop(supervised=True, estimation=False, errors=errors, wrap=plug)
    ignore = ()
    if name.startswith("ignore:"):
        ignore = (next(i for i, a in enumerate(scene.agents) if a.name == name[len("ignore:"):]),)

    def wrap(decider: Any) -> SceneProbe:
        probe.inner = decider
        return probe

    estimation = name in ("estimator", "set-membership") or name.startswith("ignore:")
    return scene.closed_loop(supervised=name != "none", estimation=estimation,
                             ignore_agents=ignore, errors=errors, wrap=wrap)


def set_membership_scene(scene: Any) -> Any:
    """``scene`` with every agent's detection replaced by the exact Def. 7 rule
    (:class:`hmhs.set_membership.SetMembershipRule` on its chain a -> c -> b)."""
    import dataclasses as dc

    agents = tuple(dc.replace(a, detection=SetMembershipDetection()) for a in scene.agents)
    return dc.replace(scene, agents=agents)


@dataclasses.dataclass(frozen=True)
class SetMembershipDetection:
    """Detection spec building the exact Def. 7 rule for an agent of a scene (chain order =
    the agent's declared mode order, events ``y_cb`` and ``y_b`` of its estimator)."""

    def build(self, scene: Any, agent: int) -> Any:
        from hmhs.set_membership import SetMembershipRule

        a = scene.agents[agent]
        est = scene.estimators[agent]
        names = a.mode_names
        events = []
        for j in range(1, len(names)):  # the event taking Reach(q̄o) to {q_j, ..., q_last}
            suffix = frozenset(names[j:])
            ev = [y for (q, y), q2 in est.transitions.items() if q == est.initial and q2 == suffix]
            if not ev:
                raise field_error(ConfigError, f"{a.name}.estimator",
                                  f"has no event from the initial estimate to {sorted(suffix)}")
            events.append(est.event_index(ev[0]))
        return SetMembershipRule(a.dynamics, [m.beta for m in a.modes], a.d_bar, scene.dt, events,
                                 speed_error=float(scene.speed_errors[agent + 1]))


def run_scene_variant(
    name: str,
    ctx: SceneContext,
    initial_state: np.ndarray,
    switch_times: np.ndarray,
    disturbance: np.ndarray,
    desired: Any,
    duration: float,
    *,
    seed: int = 0,
    disturbance_bound: Any = None,
    measurement: Any = None,
) -> dict[str, np.ndarray]:
    """:func:`run_variant` for a scene: ``initial_state`` (n, 2N+2), ``switch_times``
    (n, N, 2), ``disturbance`` (n, N, S); ``name`` also ``ignore:<agent>`` (the supervisor
    ignores that agent's zones: the negative control). Same returned arrays.

    ``disturbance_bound``: the real ``|d|`` bound (a number for every agent, or one per agent),
    larger than ``d̄`` for the negative control. ``measurement``: an
    ``hmhs.measurement.ErrorSetting`` (docs/noise.md): the scene senses through it (the scene's
    supervisor and estimators allow for its bounds and delays unless ``robust`` is False); its
    seed is mixed with ``seed`` so that each chunk gets its own error sequences.
    """
    from hmhs.simulate import SceneScenario, simulate_scene

    scene = ctx.scene
    allowed = scene_supervisors(scene)
    if name not in allowed:
        raise field_error(ConfigError, "supervisor", f"must be one of {list(allowed)}", name)
    n = initial_state.shape[0]
    probe = SceneProbe(ctx, None, n, disturbance, oracle=(name == "oracle"))
    run_scene = set_membership_scene(scene) if name == "set-membership" else scene
    if name in PLUGIN_SUPERVISORS and (measurement is not None or scene.measured):
        raise field_error(ConfigError, "supervisor", f"{name!r} decides from exact readings: it "
                          "cannot run with measurement errors or delays", name)
    errors = None
    if measurement is not None and name != "none":
        # error sequences differ per chunk: their seed combines the setting's and the chunk's
        mixed = np.random.SeedSequence([int(measurement.seed), int(seed)]).generate_state(1)[0]
        errors = dataclasses.replace(measurement, seed=int(mixed))
    loop = _scene_loop(run_scene, name, probe, errors)
    sw = [np.ascontiguousarray(switch_times[:, i, :]) for i in range(scene.n_agents)]
    scenario = SceneScenario(initial_state=initial_state, switch_times=sw, duration=duration,
                             desired_input=desired, disturbance=probe.disturbance, seed=int(seed),
                             disturbance_bound=disturbance_bound)
    res = simulate_scene(loop, scenario, record=False)
    clear = probe.clear_time.copy()
    late = np.isnan(clear) & (res.final_state[:, 0] > ctx.clear_position)
    clear[late] = res.steps * res.dt
    inconsistent = np.any(res.extra["rule_inconsistent"], axis=1)
    infeasible = np.zeros(n, dtype=bool)
    if res.sensing is not None:
        # no admissible input for the first box: outside the safety claim (counted)
        infeasible = res.sensing["initial_infeasible"].copy()
    return _variant_result(res, probe, clear, probe.b_time, inconsistent, infeasible)
