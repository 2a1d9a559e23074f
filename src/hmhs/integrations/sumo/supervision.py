"""The four-way SUMO scene as an hmhs scene and its controllers.

:func:`fourway_setup` gathers, once per process, everything an episode needs: the route paths,
the conflict zones from the network geometry (``network.conflict_zone``), each foe's modes
calibrated from the vehicle types (``calibration.calibrate``), the hmhs scene built from them,
the ego's nominal driver, and :meth:`FourwaySetup.controller` for the three supervisors of a
campaign.

The model check of SUMO's drivers, :class:`EstimateMonitor` and :func:`violations` (re-exported
here), lives in ``hmhs.integrations.sumo.monitoring``: a foe's step fits an estimate when its
speed lies between those the band's lowest and highest acceleration reach in ``dt``.

The monitor (:class:`FallbackController`) applies the same test online, before each decision:
a foe whose last step did not fit is flagged for the rest of the episode and the supervisor then
decides with that foe's physical envelope (``[−max emergencyDecel, max accel]`` of its types)
instead of its estimate. Sound from the states outside the envelope's capture set at the time of
the flag; from inside it no guarantee is claimed (the runs record ``in_capture``).
Complement to ``hmhs.monitor`` (which tests the hull of all modes): a yielding driver who
accelerates again stays inside the hull but leaves the bounds of the estimate ``{yield}``, which
only this estimate-aware test sees.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hmhs import tolerances
from hmhs._jit import njit
from hmhs.detection import moving_average_event
from hmhs.errors import ConfigError, ModelError, StateError, field_error
from hmhs.integrations.sumo.calibration import AgentCalibration, calibrate, read_vtypes
from hmhs.integrations.sumo.episode import EGO_ROUTE, FOE_ROUTES, NominalDriver
from hmhs.integrations.sumo.monitoring import MODES, EstimateMonitor, leaves_band, violations
from hmhs.integrations.sumo.network import ROUTE_FILE, RoutePath, Zone, conflict_zone, load_paths
from hmhs.kinematics import speed_error
from hmhs.supervisor.plans import decide_kernel, margin_kernel, validate_kernel, windows_kernel

__all__ = [
    "EstimateMonitor",
    "FallbackController",
    "FourwaySetup",
    "SumoStep",
    "build_scene",
    "fourway_setup",
    "scenario_setup",
    "stop_overshoot",
    "violations",
]


#: Position guard (m) of the decision's stop points (:class:`FallbackController`): far above the
#: rounding of the model's ego position (about 1e-13 m here), far below the zones' widening (15 mm).
STOP_GUARD = 1e-6

#: Estimate of a flagged foe: every mode plus the envelope mode (never reached in the model).
ENVELOPE = "envelope"


@dataclass(frozen=True)
class FourwaySetup:
    """Everything an episode of the four-way SUMO scene needs (built by :func:`fourway_setup`)."""

    dt: float
    paths: dict[str, RoutePath]
    zones: tuple[Zone, ...]
    calibration: tuple[AgentCalibration, ...]
    speed_factors: dict[str, float]
    driver: NominalDriver
    ego_vmax: float
    window: float
    gap: float
    scene: Any
    unaware_scene: Any
    measure: Callable[[np.ndarray, int], np.ndarray] | None = None
    #: the scenario it was built from (``scenario.SumoScenario``), its foe route ids in agent
    #: order, and the spawn constants of its episodes (``episode.sample_episode``)
    scenario: Any = None
    foe_routes: tuple[str, ...] = FOE_ROUTES
    spawn: Any = None
    #: SUMO foe connections whose vehicles' bodies can never touch (no zone; not supervised)
    dropped: tuple[str, ...] = ()

    @property
    def zones_end(self) -> float:
        """Ego path position where its front has left every conflict zone."""
        return max(z.ego[1] for z in self.zones)

    def controller(self, kind: str) -> Any:
        """``hmhs`` (estimators + monitor), ``unaware`` (estimates frozen at {go, yield} + monitor),
        ``hmhs-no-monitor`` (estimators, no monitor), ``none`` (no supervisor: None)."""
        if kind == "none":
            return None
        if kind == "hmhs":
            return FallbackController(self.scene, self.ego_vmax, monitor=True, gap=self.gap)
        if kind == "unaware":
            return FallbackController(self.unaware_scene, self.ego_vmax, monitor=True, gap=self.gap)
        if kind == "hmhs-no-monitor":
            return FallbackController(self.scene, self.ego_vmax, monitor=False, gap=self.gap)
        # rss is built above this module (hmhs.integrations.sumo.campaign.controller): the RSS
        # controller uses this one's step type, so this module cannot import it
        raise field_error(ConfigError, "supervisor", "must be hmhs, unaware, hmhs-no-monitor or none",
                          kind)

    def describe(self) -> dict[str, Any]:
        """The scene's numbers for a summary file."""
        return {
            "dt": self.dt,
            "window": self.window,
            "plan_family": self.scene.plan_family,
            "keep_clear_window_s": self.scene.horizon,
            "ego": {"u_bounds": list(self.scene.u_bounds), "vmax": self.ego_vmax,
                    "nominal": {"v_des": self.driver.v_des, "gain": self.driver.gain}},
            "foes": [
                {"route": r, "zone_ego": list(z.ego), "zone_foe": list(z.agent),
                 "types": list(c.types), "d_bar": c.d_bar, "beta": dict(c.beta),
                 "bands": {m: list(c.band(m)) for m in MODES}, "envelope": list(c.envelope),
                 "vmax": c.vmax}
                for r, z, c in zip(self.foe_routes, self.zones, self.calibration, strict=True)
            ],
            **({} if self.scenario is None or self.scenario.spawn is not None else {"network": {
                "net": self.scenario.name, "ego_route": list(self.scenario.ego.edges),
                "ego_lanes": list(self.scenario.ego.lanes), "junctions": list(self.scenario.junctions),
                "foe_routes": {f.id: list(f.edges) for f in self.scenario.foes},
                "dropped_foes": list(self.dropped)}}),
        }


def build_scene(zones: Any, cals: Any, dt: float, window: float, ego_vmax: float,
                u_bounds: tuple[float, float], estimation: bool = True,
                family: str = "constant", names: tuple[str, ...] = FOE_ROUTES,
                name: str = "sumo-fourway") -> Any:
    """The hmhs scene of the four-way SUMO junction (``hmhs.scene.Scene``, N = 3).

    Each foe: modes ``go``, ``yield`` and ``envelope`` (β chosen so that the hull of the three
    bands is the physical envelope; not reachable: ``initial_modes = {go, yield}``, no transition
    into it; used only for flagged foes), the transition ``go -> yield``, the estimator
    ``{go, yield} --y_yield--> {yield}`` plus the estimate ``{go, yield, envelope}``, and the
    moving-average event ``y_yield`` when the average acceleration over the window is below the
    bottom of ``go`` (``β_go − d̄``: in ``go`` the average cannot be lower, Def. 10 (i); the
    scene checks it). ``estimation=False``: no detection (the mode-unaware supervisor).
    ``names``: the foes' route ids (agent names); ``name``: the scene's (``-unaware`` appended
    without estimation).
    ``family``: the supervisor's plan family; ``constant`` (brake to a stop, or go and clear),
    which with the keep-clear rule of :class:`FallbackController` never rests inside a zone.
    """
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

    agents = []
    for route, z, c in zip(names, zones, cals, strict=True):
        both, y = frozenset(MODES), frozenset({"yield"})
        full = frozenset((*MODES, ENVELOPE))
        est = EstimatorSpec(
            modes=(both, y, full), events=("y_yield",), transitions=((both, "y_yield", y),),
            initial=both, names=("{go,yield}", "{yield}", "envelope"),
        )
        agents.append(Agent(
            name=route,
            dynamics=LongitudinalDynamics(vmin=0.0, vmax=c.vmax),
            modes=(Mode("go", c.beta["go"]), Mode("yield", c.beta["yield"]),
                   Mode(ENVELOPE, c.envelope[0] + c.d_bar)),
            d_bar=c.d_bar,
            zones=(ConflictZone(ego=z.ego, agent=z.agent),),
            transitions=(("go", "decide_to_yield", "yield"),),
            initial_modes=both,
            estimator=est,
            detection=MovingAverageDetection({"y_yield": c.band("go")[0]}) if estimation else None,
        ))
    return Scene(ego=LongitudinalDynamics(vmin=0.0, vmax=ego_vmax), u_bounds=u_bounds, agents=tuple(agents),
                 dt=dt, window=window, family=family,
                 name=name if estimation else f"{name}-unaware")


def stop_overshoot(u_low: float, dt: float) -> float:
    """Most SUMO's ballistic update can carry a braking vehicle beyond the model's stop point.

    When a vehicle at speed ``v`` would stop inside a step (``v + u dt < 0``), the model stops it
    at ``p + v² / (2|u|)`` but SUMO ends the step at ``p + v dt / 2`` with speed 0 (the average
    of the two speeds over the whole step; measured in the tests). The difference
    ``v dt/2 − v²/(2|u|)`` is largest at ``v = |u| dt / 2``: ``|u| dt² / 8`` (7.5 mm for
    ``u = −6``, ``dt = 0.1``). Steps that do not stop are exact.
    """
    return abs(float(u_low)) * float(dt) ** 2 / 8.0


class FallbackController:
    """The scene's estimators and supervisor for SUMO, with the estimate-aware monitor and the
    keep-clear rule (module docstring).

    ``step(x, u_desired)`` returns ``u``, ``overridden``, ``estimate`` (flagged foes: the
    envelope estimate), ``in_capture`` (no admissible input: the supervisor fell back to eq. (4)),
    ``margin`` (s), ``flags`` (per foe: flagged so far) and ``delta``. The applied input is also
    capped so that the ego's speed stays at most ``vmax`` (SUMO does not saturate a vehicle in
    speed mode 0; the model does).

    Keep-clear (``keep_clear=True``): a zone whose foe, by its estimate, stops before it (window
    ``t_in = t_out = inf``, e.g. ``{yield}``) is not dropped; it gets the window
    ``[max(H, t_in^0), inf)`` instead, ``H`` the scene's horizon and ``t_in^0`` the foe's entry
    time under its initial estimate. A plan then either never enters that zone or leaves it
    within that time: the ego never comes to rest inside the zone of a foe that has not passed
    it. SUMO's yielders wait for a vehicle that is crossing, but accept the gap when the vehicle
    they yield to stands still (the replayed collisions: "yields, then goes"); with the rule the
    ego is at rest only before such a zone, where a foe that sets off again is harmless (it is
    flagged at its first step and the ego stays behind it). Soundness of the decision is
    unchanged: the window is constant while the foe keeps yielding and contains the foe's true
    window (empty), so it shrinks by at least ``dt`` per step as recursive feasibility needs
    (``hmhs.supervisor.plans``); ``t_in^0`` keeps the window inside the one of the coarser
    estimate, so refining ``{go, yield} -> {yield}`` never enlarges the capture set. Used with
    the ``constant`` plan family (brake to a stop, or go and clear): ``switch-once`` plans
    "brake, wait, then go" could still rest inside such a zone for up to ``H``.

    Stop guard: the plan family's "brake to a stop before the zone" has no slack in position (a
    plan that stops exactly at the zone's start is feasible, one that stops 1e-14 m later is
    not), and the nearest admissible input on the braking side is exactly such a plan. Rounding
    of the next state then loses it (seen in SUMO: the state fell into the capture set without
    any foe leaving its model). So the input is chosen with the AFTER constraints tested
    ``STOP_GUARD`` ahead of the ego (``decide_windows``' robust form, ego_after); if nothing
    passes that test, full braking ``u_L`` when it passes the plain test (the tail of the plan
    chosen before, which kept ``STOP_GUARD`` of slack), else the plain decision. Every applied
    input passes the plain test unless no input does (then eq. (4), ``in_capture``).

    Standstills: the ego SUMO moves is the model's ego plus an offset ``Δ >= 0``. SUMO's
    ballistic update cannot stop a vehicle inside a step: an input ``u`` with ``v + u dt < 0``
    ends the step at ``p + v dt/2``, speed 0, which is exactly the model's motion under
    ``u' = −v/dt`` (stop at the end of the step), up to :func:`stop_overshoot` beyond the model's
    stop point under ``u``. The controller tracks the model's ego (``p_model = p_SUMO − Δ``, Δ
    measured every step from SUMO's displacement against the model's for the applied input) and
    supervises it; the scene's ego zones start ``gap`` earlier (:func:`fourway_setup`: two
    stops' worth), so while ``Δ <= gap`` the real ego is in a zone only when the model's ego is
    in the widened one (sound). ``gap_exceeded`` counts the steps where ``Δ > gap`` (then no
    guarantee is claimed). Two rules keep Δ from adding up (``standstill=True``):

    - *stop at the step's end*: when the decided input stops the ego inside the step, the
      controller applies ``u' = −v/dt`` (what SUMO executes anyway) if ``u'`` passes the
      decision itself (a decision with ``u_desired = u'`` that keeps it, guarded); the model then
      moves as SUMO does and Δ does not grow. Otherwise it applies ``u`` and Δ grows by SUMO's
      overshoot (``clamp_steps`` / ``overshoot_steps`` count both cases);
    - *re-anchoring*: while ``Δ > STOP_GUARD``, the state with ``Δ = 0`` (the model's ego at SUMO's
      position) is decided first; if it has an admissible input under the guarded test (outside
      the capture set with ``STOP_GUARD`` to spare), the model's ego is moved there (``Δ = 0``)
      and that decision is applied (``reanchor_steps``). Sound: the guarantee needs, at every
      step, a model state outside the capture set and ``0 <= Δ <= gap``; both hold for the
      re-anchored state, and recursive feasibility (``hmhs.supervisor.plans``) continues from
      it.

    The whole step (state check, monitor, detection and estimator, windows, decision) runs in
    one numba call (:func:`_step_kernel`); ``step`` itself only checks arguments and packs the
    result. Needs moving-average or no detection for every foe (the four-way scene's rules),
    else ``ModelError``.
    """

    def __init__(self, scene: Any, ego_vmax: float, monitor: bool = True, gap: float = 0.0,
                 keep_clear: bool = True, standstill: bool = True) -> None:
        from hmhs.detection import MovingAverageThresholdRule, SilentRule

        self.scene = scene
        self.gap = float(gap)
        self.sup = scene.supervisor()
        n = scene.n_agents
        ests = scene.estimators
        self.monitor = bool(monitor)
        self.keep_clear = bool(keep_clear)
        self.standstill = bool(standstill)
        self.ego_vmax = float(ego_vmax)
        self.horizon = float(scene.horizon)
        self.dt = float(scene.dt)
        self.full = frozenset((*MODES, ENVELOPE))
        kc = self._kc = self.sup.kernel_arrays()
        self._nz = nz = len(self.sup.zones)
        self._ul, self._uh = (float(b) for b in self.sup.u_bounds)
        self._dim = int(scene.state_dim)
        # detection rules as arrays (Sec. VIII moving average; SilentRule: no thresholds)
        rules = [scene.detection_rule(i) for i in range(n)]
        windows = {r.window_steps for r in rules if isinstance(r, MovingAverageThresholdRule)}
        if len(windows) > 1:
            raise field_error(ModelError, "detection", "must share one window for all agents",
                              sorted(windows))
        w = windows.pop() if windows else 1
        window_s = next((r.window for r in rules if isinstance(r, MovingAverageThresholdRule)), 1.0)
        nt = max([len(r.thresholds) for r in rules if isinstance(r, MovingAverageThresholdRule)] + [1])
        self._th_idx = np.zeros((n, nt), dtype=np.int64)
        self._th_val = np.zeros((n, nt))
        th_n = np.zeros(n, dtype=np.int64)
        det_guard = np.zeros(n)
        for i, r in enumerate(rules):
            if isinstance(r, MovingAverageThresholdRule):
                th_n[i] = len(r.thresholds)
                det_guard[i] = r.guard
                for t, (ev, th) in enumerate(r.thresholds):  # descending: a later one overrides
                    self._th_idx[i, t], self._th_val[i, t] = ev, th
            elif not isinstance(r, SilentRule):
                raise field_error(ModelError, f"agents[{i}].detection",
                                  "must be a moving-average rule or none for the SUMO controller",
                                  type(r).__name__)
        m = max(len(e.modes) for e in ests)
        ne = max(e.transition_table.shape[1] for e in ests)
        self._table = np.zeros((n, m, ne), dtype=np.int64)
        # estimator mode j of agent i -> its row in the supervisor's bounds (the same sets)
        self._rows_map = np.zeros((n, m), dtype=np.int64)
        init_idx = np.zeros(n, dtype=np.int64)
        for i, e in enumerate(ests):
            t = e.transition_table
            self._table[i, : t.shape[0], : t.shape[1]] = t
            self._rows_map[i, : len(e.modes)] = [self.sup.estimates[i].index(q) for q in e.modes]
            init_idx[i] = e.index(e.initial)
        self._init_idx = init_idx
        full_row = self.sup.estimate_index([self.full] * n)
        init_row = self.sup.estimate_index(scene.initial_estimate)
        self._dyn = [scene.ego, *(a.dynamics for a in scene.agents)]
        mon_guard = np.array([tolerances.guard(float(a.dynamics.vmax), atol=tolerances.EVENT_GUARD)
                              for a in scene.agents])
        self._P = np.array([self.dt, self.horizon, self.gap, self.ego_vmax, STOP_GUARD,
                            float(self.keep_clear), float(self.monitor), float(window_s),
                            float(self.standstill)])
        # per-agent floats (rows _AF_*) and ints (rows _AI_*), each row contiguous
        self._AF = np.zeros((4, n))
        self._AF[_AF_MON_GUARD], self._AF[_AF_DET_GUARD] = mon_guard, det_guard
        self._AI = np.zeros((6, n), dtype=np.int64)
        self._AI[_AI_FULL], self._AI[_AI_INIT], self._AI[_AI_THN] = full_row, init_row, th_n
        self._hist = np.full((w + 1, n), np.nan)
        self._Zf = np.empty((4, nz))
        self._Zi = np.empty((3, nz), dtype=np.int64)
        self._act = np.empty(nz, dtype=np.bool_)
        self._F = np.zeros(5)
        self._C = np.zeros(_C_LEN, dtype=np.int64)
        self._out = np.zeros(6)
        self.flags = np.zeros(n, dtype=np.bool_)
        self._est_of: dict[int, tuple[frozenset[str], ...]] = {}  # estimate key -> joint estimate
        # the kernel's arguments after (x, u_desired), built once (step() is called every 0.1 s
        # of simulated time, and its Python part is half its cost)
        self._args = (kc["e"], kc["tol"], kc["agents"], kc["zone_agent"], kc["zones"], kc["acc"],
                      int(kc["kind"]), int(kc["horizon_steps"]), float(kc["resolution"]), self._P,
                      self._F, self._C, self._AF, self._AI, self.flags, self._th_idx,
                      self._th_val, self._table, self._rows_map, self._hist, self._Zf, self._Zi,
                      self._act, self._out)
        self.reset()

    def reset(self) -> None:
        """Start an episode: estimates at their initial value, no flags, Δ = 0."""
        self._AF[_AF_MON_PREV] = 0.0
        self._AF[_AF_FLAG_T] = np.nan
        self._AI[_AI_IDX] = self._init_idx
        self._AI[_AI_CAP] = -1
        self._hist[:] = np.nan
        self._F[:] = 0.0
        self._C[:] = 0
        self.flags[:] = False

    # counters and per-foe records (views of the kernel's state)
    k = property(lambda self: int(self._C[_C_K]), doc="Steps taken since :meth:`reset`.")
    delta = property(lambda self: float(self._F[_F_DELTA]), doc="Δ = SUMO's ego − the model's (m).")
    max_delta = property(lambda self: float(self._F[_F_MAX_DELTA]), doc="Largest Δ so far (m).")
    capped = property(lambda self: int(self._C[_C_CAPPED]), doc="Steps with the input capped at vmax.")
    gap_exceeded = property(lambda self: int(self._C[_C_GAP]), doc="Steps with Δ > gap.")
    keep_clear_steps = property(lambda self: int(self._C[_C_KC]), doc="Steps with a keep-clear window.")
    guard_steps = property(lambda self: int(self._C[_C_GUARD]), doc="Steps whose guarded test failed.")
    clamp_steps = property(lambda self: int(self._C[_C_CLAMP]),
                           doc="Stopping steps applied as u' = −v/dt (class docstring).")
    overshoot_steps = property(lambda self: int(self._C[_C_OVERSHOOT]),
                               doc="Stopping steps where u' did not pass (Δ grows).")
    reanchor_steps = property(lambda self: int(self._C[_C_REANCHOR]), doc="Steps re-anchored to Δ = 0.")

    @property
    def flag_times(self) -> list[float | None]:
        """Per foe, the time (s) of its flag, or None."""
        return [None if math.isnan(t) else float(t) for t in self._AF[_AF_FLAG_T]]

    @property
    def flag_captured(self) -> list[bool | None]:
        """Per flagged foe, whether the state was in the capture set at the first decision after
        its flag (no guarantee claimed then), else None."""
        return [None if c < 0 else bool(c) for c in self._AI[_AI_CAP]]

    def windows(self, rows: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-zone windows ``(t_in, t_out)`` for the supervisor's estimate rows ``rows`` at the
        (validated) state ``x``, with the keep-clear windows (class docstring)."""
        t_in, t_out = np.empty(self._nz), np.empty(self._nz)
        kc = self._kc
        _keep_clear_windows(kc["agents"], kc["zone_agent"], kc["zones"], kc["acc"],
                            np.asarray(rows, dtype=np.int64), self._AI[_AI_INIT],
                            np.asarray(x, dtype=np.float64), self.horizon, self.keep_clear, t_in, t_out,
                            self._Zf[2], self._Zf[3])
        return t_in, t_out

    def step(self, x: Any, u_desired: float) -> Any:
        """Observe SUMO's state ``x`` (path positions and speeds, ego first) and decide."""
        ud = float(u_desired)
        if not self._ul <= ud <= self._uh:
            raise field_error(StateError, "u_desired", f"must be in [{self._ul}, {self._uh}]", ud)
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self._dim,):
            raise field_error(StateError, "x_measured", f"must have {self._dim} entries", x.shape)
        _step_kernel(x, ud, *self._args)
        u, over, margin, inside, key, bad = self._out.tolist()  # Python numbers (_O_* order)
        if bad >= 0:  # plans.validate_kernel's column
            c = int(bad)
            if c % 2 == 0:
                raise field_error(StateError, f"x_measured[{c}]", "must be finite", float(x[c]))
            raise speed_error(f"x_measured[{c}]", self._dyn[c // 2], float(x[c]))
        est = self._est_of.get(key)
        if est is None:
            rows = self._AI[_AI_ROWS]
            est = self._est_of[key] = tuple(self.sup.estimates[i][r] for i, r in enumerate(rows))
        d = float(self._F[_F_DELTA])
        return SumoStep(u, over != 0.0, est, inside != 0.0, margin, self.flags.copy(), d, d)


# layout of FallbackController's kernel state (rows of _AF / _AI, entries of _F / _C / _out)
_AF_MON_GUARD, _AF_DET_GUARD, _AF_MON_PREV, _AF_FLAG_T = range(4)
_AI_FULL, _AI_INIT, _AI_THN, _AI_IDX, _AI_CAP, _AI_ROWS = range(6)
_F_DELTA, _F_MAX_DELTA, _F_PREV_P, _F_PREV_V, _F_PREV_U = range(5)
(_C_K, _C_CAPPED, _C_GAP, _C_KC, _C_GUARD, _C_CLAMP, _C_OVERSHOOT, _C_REANCHOR,
 _C_LEN) = range(9)
_O_U, _O_OVER, _O_MARGIN, _O_INSIDE, _O_KEY, _O_BAD = range(6)


@njit(cache=True)
def _step_kernel(x, ud, e, tol, agents, zone_agent, zones, acc, kind, S, res, P, F, C, AF, AI,
                 flags, th_idx, th_val, table, rows_map, hist, Zf, Zi, act, out):
    """One :meth:`FallbackController.step` (class docstring), state in the arrays ``P`` (params:
    dt, horizon, gap, ego vmax, stop guard, keep-clear, monitor, window (s), standstill), ``F``,
    ``C``, ``AF``, ``AI``, ``flags``, ``hist`` (the moving averages' speed history). Writes
    ``out``: u, overridden, margin, in capture, estimate key, and the first bad column of ``x``
    (-1: none; then nothing else is changed)."""
    n = agents.shape[0]
    dt = P[0]
    xm = x.copy()  # the model's state: speeds clipped to range, then the ego at SUMO's position − Δ
    code = validate_kernel(e, agents, tol, xm)
    if code:
        out[_O_BAD] = code - 1
        return
    out[_O_BAD] = -1
    k = C[_C_K]
    if k > 0:  # SUMO's ego displacement against the model's (exact but at stops)
        v0, u0 = F[_F_PREV_V], F[_F_PREV_U]
        if v0 + u0 * dt >= 0:
            model_dp = v0 * dt + 0.5 * u0 * dt * dt
        else:
            model_dp = v0 * v0 / (2.0 * -u0)
        F[_F_DELTA] += (x[0] - F[_F_PREV_P]) - model_dp
        F[_F_MAX_DELTA] = max(F[_F_MAX_DELTA], F[_F_DELTA])
        if F[_F_DELTA] > P[2]:
            C[_C_GAP] += 1
    F[_F_PREV_P], F[_F_PREV_V] = x[0], x[1]
    xm[0] -= F[_F_DELTA]
    # the monitor: the last step of every unflagged foe against its estimate's bounds
    idx = AI[_AI_IDX]
    if P[6] > 0.0:
        for i in range(n):
            v1 = xm[3 + 2 * i]
            if k > 0 and not flags[i]:
                r = rows_map[i, idx[i]]
                if leaves_band(agents[i], AF[_AF_MON_PREV, i], v1, acc[i, r, 0], acc[i, r, 1], dt,
                                0.0, AF[_AF_MON_GUARD, i]):
                    flags[i] = True
                    AF[_AF_FLAG_T, i] = k * dt
            AF[_AF_MON_PREV, i] = v1
    # detection (moving average, Sec. VIII) and the estimator's transition (Def. 10)
    w = hist.shape[0] - 1
    slot = k % (w + 1)
    for i in range(n):
        hist[slot, i] = xm[3 + 2 * i]
    for i in range(n):
        ev = 0
        if k >= w:
            _, ev = moving_average_event(xm[3 + 2 * i], hist[(k - w) % (w + 1), i], P[7], th_idx[i],
                                         th_val[i], AI[_AI_THN, i], AF[_AF_DET_GUARD, i])
        idx[i] = table[i, idx[i], ev]
    rows = AI[_AI_ROWS]
    key = 0
    flagged = False
    for i in range(n):
        if flags[i]:
            rows[i] = AI[_AI_FULL, i]
            flagged = True
        else:
            rows[i] = rows_map[i, idx[i]]
        key = key * acc.shape[1] + rows[i]
    t_in, t_out = Zf[0], Zf[1]
    if _keep_clear_windows(agents, zone_agent, zones, acc, rows, AI[_AI_INIT], xm, P[1], P[5] > 0.0,
                           t_in, t_out, Zf[2], Zf[3]):
        C[_C_KC] += 1
    lo, hi, fl = Zi[0], Zi[1], Zi[2]
    p, v = xm[0], xm[1]
    decided = False
    # re-anchoring: the model's ego at SUMO's position (not for rounding-sized offsets, which
    # cannot add up to anything the zones' widening would notice)
    if P[8] > 0.0 and F[_F_DELTA] > P[4]:
        u, o, m, guarded = guarded_decision(e, tol, zones, t_in, t_out, x[0], v, x[0], v, ud, dt,
                                             kind, S, res, act, lo, hi, fl, P[4])
        if not guarded:
            F[_F_DELTA] = 0.0
            p = x[0]
            decided = True
            C[_C_REANCHOR] += 1
    if not decided:
        u, o, m, guarded = guarded_decision(e, tol, zones, t_in, t_out, p, v, p, v, ud, dt, kind, S,
                                             res, act, lo, hi, fl, P[4])
    if guarded:
        C[_C_GUARD] += 1
    inside = m < 0.0
    if flagged:
        for i in range(n):
            if flags[i] and AI[_AI_CAP, i] < 0:
                AI[_AI_CAP, i] = 1 if inside else 0
    cap = (P[3] - v) / dt
    if u > cap:  # emulate the model's speed saturation at vmax (SUMO would exceed it)
        u = cap
        C[_C_CAPPED] += 1
    if P[8] > 0.0 and v > 0.0 and v + u * dt < 0.0:  # stops inside the step: SUMO moves as u'
        u2 = -v / dt
        ua, oa, ma, ga = guarded_decision(e, tol, zones, t_in, t_out, p, v, p, v, u2, dt, kind, S,
                                           res, act, lo, hi, fl, P[4])
        if not ga and not oa:
            u = u2
            C[_C_CLAMP] += 1
        else:
            C[_C_OVERSHOOT] += 1
    F[_F_PREV_U] = u
    C[_C_K] = k + 1
    out[_O_U], out[_O_OVER], out[_O_MARGIN] = u, 1.0 if o else 0.0, m
    out[_O_INSIDE], out[_O_KEY] = 1.0 if inside else 0.0, key


@njit(cache=True)
def _keep_clear_windows(agents, zone_agent, zones, acc, rows, init_rows, x, horizon, keep_clear,
                        t_in, t_out, t_in0, t_out0):
    """Lemma 1 windows of the estimate rows (``plans.windows_kernel``); with ``keep_clear``, a
    zone whose foe stops before it (``t_in = t_out = inf``) gets ``[max(horizon, t_in0), inf)``,
    ``t_in0`` its entry time under the initial rows (:class:`FallbackController`). Returns
    whether any zone got a keep-clear window."""
    windows_kernel(agents, zone_agent, zones, acc, rows, x, t_in, t_out)
    hit = False
    if keep_clear:
        for z in range(zones.shape[0]):
            if t_in[z] == math.inf and t_out[z] == math.inf:
                if not hit:
                    windows_kernel(agents, zone_agent, zones, acc, init_rows, x, t_in0, t_out0)
                    hit = True
                t_in[z] = max(horizon, t_in0[z])
    return hit


@njit(cache=True)
def guarded_decision(e, tol, zones, t_in, t_out, pb, vb, pa, va, ud, dt, kind, S, res, act, lo,
                      hi, fl, guard):
    """``(u, overridden, margin, guarded)``: the decision of ``PlanSupervisor.decide_windows``
    (ego state ``(pb, vb)`` for the BEFORE constraints, ``(pa, va)`` for the AFTER ones: the
    same point for exact readings, the corners of the box in ``measured``) with the AFTER
    constraints tested ``guard`` ahead of the ego; if no input passes that (margin < 0), full
    braking if it passes the plain test, else the plain decision (``guarded``: the guarded test
    failed)."""
    u, o = decide_kernel(e, tol, zones, t_in, t_out, pb, vb, pa + guard, va, ud, dt, kind, S, res,
                         act, lo, hi, fl)
    m = margin_kernel(e, tol, zones, t_in, t_out, pb, vb, pa + guard, va, u, dt, kind, S, act, lo,
                      hi, fl)
    if m >= 0.0:
        return u, o, m, False
    ul = e[5]
    u2, o2 = decide_kernel(e, tol, zones, t_in, t_out, pb, vb, pa, va, ul, dt, kind, S, res, act,
                           lo, hi, fl)
    m2 = margin_kernel(e, tol, zones, t_in, t_out, pb, vb, pa, va, u2, dt, kind, S, act, lo, hi,
                       fl)
    if not o2 and m2 >= 0.0:
        return ul, ul != ud, m2, True
    u, o = decide_kernel(e, tol, zones, t_in, t_out, pb, vb, pa, va, ud, dt, kind, S, res, act,
                         lo, hi, fl)
    m = margin_kernel(e, tol, zones, t_in, t_out, pb, vb, pa, va, u, dt, kind, S, act, lo, hi, fl)
    return u, o, m, True


class SumoStep(NamedTuple):
    """One decision of the SUMO controllers (:class:`FallbackController`,
    ``measured.MeasuredFallbackController``; a named tuple: built every step, cheaply).
    ``delta`` is SUMO's ego ahead of the model's (m), ``delta_lo`` its lower bound (the same
    number for exact readings)."""

    u: float
    overridden: bool
    estimate: tuple[frozenset[str], ...]
    in_capture: bool
    margin: float
    flags: np.ndarray
    delta: float
    delta_lo: float


@functools.lru_cache(maxsize=4)
def fourway_setup(dt: float = 0.1, window: float = 0.5) -> FourwaySetup:
    """The four-way SUMO scene at step ``dt`` with detection window ``window`` (cached per process):
    :func:`scenario_setup` of ``scenario.fourway_scenario()``."""
    from hmhs.integrations.sumo.scenario import fourway_scenario

    return scenario_setup(fourway_scenario(), dt, window)


@functools.lru_cache(maxsize=8)
def scenario_setup(scenario: Any, dt: float = 0.1, window: float = 0.5) -> FourwaySetup:
    """The hmhs scene of a SUMO scenario (``scenario.SumoScenario``) at step ``dt`` (cached).

    Route paths from the network (``network.route_path``), one conflict zone per foe route
    (``network.conflict_zone``; a foe SUMO lists whose vehicle can never touch the ego's is
    dropped and named in ``dropped``), each foe's modes calibrated from the scenario's foe types
    at the largest lane speed of all foe routes (one calibration for every foe: the monitor
    needs shared bounds), the ego's zones widened by two stop overshoots, the spawn constants.

    Raises
    ------
    ConfigError
        No foe route meets the ego's route (``--routes``), or the ego's route ends less than
        the episode's clearing distance after its last zone (``--ego-route``).
    ModelError
        The vehicle types cannot be calibrated (``calibration.calibrate``).

    Examples
    --------
    >>> from hmhs.integrations.sumo.supervision import fourway_setup
    >>> [round(z.ego[0], 3) for z in fourway_setup().zones]
    [196.51, 199.71, 197.11]
    """
    from dataclasses import replace

    from hmhs.integrations.sumo.network import route_path
    from hmhs.integrations.sumo.scenario import read_net, spawn_of

    net = read_net(scenario.net_file)
    fourway = scenario.spawn is not None
    paths = (load_paths() if fourway else
             {r.id: route_path(net, r.id, r.edges, r.lanes) for r in (scenario.ego, *scenario.foes)})
    vt = read_vtypes(scenario.vtype_file)
    ego_t = vt["ego"] if "ego" in vt else read_vtypes(ROUTE_FILE)["ego"]
    foes = [vt[k] for k in scenario.foe_types]
    # one lane speed for every foe (the largest on any foe route): shared bounds
    speed = max(max(net.getLane(ln).getSpeed() for ln in paths[f.id].lanes) for f in scenario.foes)
    zones, cals, kept, dropped = [], [], [], []
    for f in scenario.foes:
        try:
            c = calibrate(foes, lane_speed=_route_speed(f.id) if fourway else speed)
        except ModelError as exc:
            if fourway:
                raise
            raise field_error(ConfigError, "--routes", f"vehicle types the modes cannot express: {exc}",
                              list(scenario.foe_types)) from None
        z = conflict_zone(paths[EGO_ROUTE], paths[f.id], (ego_t.length, ego_t.width), (c.length, c.width),
                          local_margin=not fourway)
        if z is None:
            if fourway:
                raise ModelError(f"route {f.id}: does not meet the ego's route")
            dropped.append(f.id)
            continue
        kept.append(f)
        cals.append(c)
        zones.append(z)
    if not kept:
        raise field_error(ConfigError, "--routes", "has no foe route that meets the ego's route",
                          [f.id for f in scenario.foes])
    if dropped:
        scenario = replace(scenario, foes=tuple(kept))
    driver = NominalDriver()
    u_bounds = (driver.u_low, driver.u_high)
    ego_vmax = 25.0
    gap = 2.0 * stop_overshoot(driver.u_low, dt)  # two standstills' worth (FallbackController)
    zones = [Zone(ego=(z.ego[0] - gap, z.ego[1]), agent=z.agent, radius=z.radius,
                  chord_margin=z.chord_margin) for z in zones]
    if not fourway and paths[EGO_ROUTE].length < max(z.ego[1] for z in zones) + 10.0:
        raise field_error(ConfigError, "--ego-route", "must go on at least 10 m after its last conflict "
                          "zone (the episode ends there)", list(scenario.ego.edges))
    names = scenario.foe_route_ids
    sname = "sumo-fourway" if fourway else f"sumo-{scenario.name}"
    return FourwaySetup(
        dt=float(dt), paths=paths, zones=tuple(zones), calibration=tuple(cals),
        speed_factors={k: vt[k].speedFactor for k in scenario.foe_types}, driver=driver, ego_vmax=ego_vmax,
        window=float(window), gap=gap,
        scene=build_scene(zones, cals, dt, window, ego_vmax, u_bounds, estimation=True, names=names,
                          name=sname),
        unaware_scene=build_scene(zones, cals, dt, window, ego_vmax, u_bounds, estimation=False,
                                  names=names, name=sname),
        scenario=scenario, foe_routes=names,
        spawn=spawn_of(scenario, paths, zones, net, {k: vt[k].speedFactor for k in scenario.foe_types}),
        dropped=tuple(dropped),
    )


def _route_speed(route: str) -> float:
    """Largest lane speed on a route of the shipped network (m/s), read from the network."""
    from hmhs.integrations.sumo.network import NET_FILE

    net = _net(str(NET_FILE))
    return max(net.getLane(lane).getSpeed() for lane in load_paths()[route].lanes)


@functools.lru_cache(maxsize=2)
def _net(path: str) -> Any:
    import sumolib

    return sumolib.net.readNet(path, withInternal=True)


