"""The four-way SUMO scene as an hmhs scene, its controllers, and the model check of SUMO's drivers.

:func:`fourway_setup` gathers, once per process, everything an episode needs: the route paths,
the conflict zones from the network geometry (``network.conflict_zone``), each foe's modes
calibrated from the vehicle types (``calibration.calibrate``), the hmhs scene built from them,
the ego's nominal driver, and :meth:`FourwaySetup.controller` for the three supervisors of a
campaign.

:func:`violations` checks the calibration on a recorded episode: a foe's step from speed ``v0``
to ``v1`` is tested as in the per-step test of ``hmhs.monitor.ModelMonitor`` (:class:`EstimateMonitor`:
``v1`` must lie between the speeds the lowest and highest acceleration of the band reach from
``v0`` in ``dt``, saturation included, within the guard band and the speed error bound; exact
for SUMO's ballistic update).
A step is a violation of the estimate if it fails the test with the acceleration bounds the
supervisor used for that step (``scene.accel_bounds`` of the estimate: the bounds of
``Reach(q̂)``, Lemma 1), and a violation of every mode if it fails with their hull too (e.g.
SUMO's emergency braking).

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
from typing import Any

import numpy as np
from numba import njit

from hmhs import tolerances
from hmhs.errors import ConfigError, ModelError, StateError, field_error
from hmhs.integrations.sumo.calibration import FOE_TYPES, AgentCalibration, calibrate, read_vtypes
from hmhs.integrations.sumo.episode import EGO_ROUTE, FOE_ROUTES, NominalDriver
from hmhs.integrations.sumo.network import ROUTE_FILE, RoutePath, Zone, conflict_zone, load_paths
from hmhs.kinematics import kernel_tolerances, state_after
from hmhs.supervisor.plans import PlanDecision, decide_kernel, margin_kernel, windows_kernel

__all__ = [
    "EstimateMonitor",
    "FallbackController",
    "FourwaySetup",
    "build_scene",
    "fourway_setup",
    "stop_overshoot",
    "violations",
]

#: The modes of every foe, in chain order (go -> yield; calibration module).
MODES: tuple[str, ...] = ("go", "yield")


class EstimateMonitor:
    """Per-step test of every foe's speed reading against the bounds of each estimate.

    The per-step test of :class:`hmhs.monitor.ModelMonitor` (same semantics: a reading ``v1``
    after ``v0`` fits the band ``[lo, hi]`` iff it lies between the speeds
    ``hmhs.kinematics.advance`` reaches from ``v0`` in ``dt`` under ``lo`` and under ``hi``,
    saturation included, widened by the speed error bound and the guard band of
    ``hmhs.tolerances``), evaluated for every foe and every estimator mode ``q̂`` of the scene
    (bands ``scene.accel_bounds[i][q̂]``, the bounds the supervisor uses) in one call per step
    (``ModelMonitor`` holds one band set and would need one call per estimate).
    :meth:`update` returns, per estimator mode, which foes' last step failed; the caller reads
    the entry of the estimate in force.
    One numba kernel per step (``hmhs.kinematics.state_after`` per foe and band, the closed form
    ``advance`` evaluates).
    Needs every foe to share its dynamics and bounds (true for the four-way scene: all foes are
    calibrated from the same types), else ``ModelError``.
    """

    def __init__(self, scene: Any, speed_error: float = 0.0) -> None:
        first = scene.agents[0]
        for i, a in enumerate(scene.agents):
            if a.dynamics != first.dynamics or scene.accel_bounds[i] != scene.accel_bounds[0]:
                raise field_error(ModelError, f"agents[{i}]", "must share dynamics and bounds with agents[0]",
                                  a.name)
        self.n = scene.n_agents
        self.dt = float(scene.dt)
        self.dynamics = first.dynamics
        self.estimates = tuple(scene.accel_bounds[0])
        self._lo = np.array([scene.accel_bounds[0][q][0] for q in self.estimates])
        self._hi = np.array([scene.accel_bounds[0][q][1] for q in self.estimates])
        self._prm = np.array(first.dynamics.params, dtype=np.float64)
        self.speed_error = float(speed_error)
        self.guard = tolerances.guard(float(first.dynamics.vmax), atol=tolerances.EVENT_GUARD)
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None

    def update(self, speeds: np.ndarray, time: float = 0.0) -> dict[frozenset[str], np.ndarray]:
        """Feed the foes' speed readings of one step; per estimate, the foes whose step failed."""
        bad = self.update_rows(speeds)
        return {q: bad[j] for j, q in enumerate(self.estimates)}

    def update_rows(self, speeds: np.ndarray) -> np.ndarray:
        """:meth:`update` as a bool array ``(estimates, N)`` (rows in :attr:`estimates` order)."""
        v = np.asarray(speeds, dtype=float).reshape(self.n)
        prev, self._prev = self._prev, v.copy()
        out = np.zeros((len(self.estimates), self.n), dtype=np.bool_)
        if prev is not None:
            _band_test(self._prm, prev, v, self._lo, self._hi, self.dt, self.speed_error,
                       self.guard, out)
        return out


# Not cached (cache=False): numba's cache of a function is keyed by its own source file only, so
# a cached kernel that calls kernels of another module (plans, kinematics) keeps running the old
# callee after that module changes (seen here: after the rebase onto a new plans._decide_core
# this file's cached decision kernel still used the old one). Compiling costs a few seconds per
# process.
@njit(cache=False)
def _band_test(prm, prev, v, lo, hi, dt, e, guard, out):
    """``out[j, i]``: foe ``i``'s step ``prev[i] -> v[i]`` leaves band ``j`` (``lo[j], hi[j]``):
    ``v[i]`` is not between the speeds ``hmhs.kinematics.state_after`` reaches in ``dt`` from
    ``prev[i] ∓ e`` under the band's bottom and top (saturated), widened by ``e + guard``."""
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    for i in range(v.shape[0]):
        v_lo = min(max(prev[i] - e, vmin), vmax)
        v_hi = min(max(prev[i] + e, vmin), vmax)
        for j in range(lo.shape[0]):
            low = state_after(k1 * lo[j] - k3, k2, v_lo, vmin, vmax, dt)[1]
            high = state_after(k1 * hi[j] - k3, k2, v_hi, vmin, vmax, dt)[1]
            out[j, i] = v[i] < low - e - guard or v[i] > high + e + guard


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
        raise field_error(ConfigError, "supervisor", "must be hmhs, unaware, hmhs-no-monitor or none", kind)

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
                for r, z, c in zip(FOE_ROUTES, self.zones, self.calibration, strict=True)
            ],
        }


def build_scene(zones: Any, cals: Any, dt: float, window: float, ego_vmax: float,
                u_bounds: tuple[float, float], estimation: bool = True,
                family: str = "constant") -> Any:
    """The hmhs scene of the four-way SUMO junction (``hmhs.scene.Scene``, N = 3).

    Each foe: modes ``go``, ``yield`` and ``envelope`` (β chosen so that the hull of the three
    bands is the physical envelope; not reachable: ``initial_modes = {go, yield}``, no transition
    into it; used only for flagged foes), the transition ``go -> yield``, the estimator
    ``{go, yield} --y_yield--> {yield}`` plus the estimate ``{go, yield, envelope}``, and the
    moving-average event ``y_yield`` when the average acceleration over the window is below the
    bottom of ``go`` (``β_go − d̄``: in ``go`` the average cannot be lower, Def. 10 (i); the
    scene checks it). ``estimation=False``: no detection (the mode-unaware supervisor).
    ``family``: the supervisor's plan family; ``constant`` (brake to a stop, or go and clear),
    which with the keep-clear rule of :class:`FallbackController` never rests inside a zone.
    """
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

    agents = []
    for route, z, c in zip(FOE_ROUTES, zones, cals, strict=True):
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
                 name="sumo-fourway" if estimation else "sumo-fourway-unaware")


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

    The ego SUMO moves is the model's ego plus an offset ``Δ >= 0`` that grows only in steps
    where the ego comes to a standstill (:func:`stop_overshoot`). The controller tracks the
    model's ego (``p_model = p_SUMO − Δ``, Δ measured every step from SUMO's displacement
    against the model's for the applied input) and supervises it; the scene's ego zones start
    ``gap`` earlier (:func:`fourway_setup`: two stops' worth), so while ``Δ <= gap`` the real ego
    is in a zone only when the model's ego is in the widened one (sound). ``gap_exceeded``
    counts the steps where ``Δ > gap`` (then no guarantee is claimed).
    """

    def __init__(self, scene: Any, ego_vmax: float, monitor: bool = True, gap: float = 0.0,
                 keep_clear: bool = True) -> None:
        from hmhs.estimator import OnlineEstimate

        self.scene = scene
        self.gap = float(gap)
        self.sup = scene.supervisor()
        ests = scene.estimators
        n = scene.n_agents
        # agents with one estimator and one detection rule (the four-way scene: every foe is
        # calibrated from the same types) run as one batch of n, else one estimator each
        same = all(a.detection == scene.agents[0].detection and a.estimator == scene.agents[0].estimator
                   and np.array_equal(e.transition_table, ests[0].transition_table)
                   for a, e in zip(scene.agents, ests, strict=True))
        self._online = ([OnlineEstimate(ests[0], scene.detection_rule(0), batch=n)] if same else
                        [OnlineEstimate(e, scene.detection_rule(i), batch=1) for i, e in enumerate(ests)])
        self._modes = [tuple(e.modes) for e in ests]
        self._agents = np.arange(n)
        # estimator mode j of agent i -> its row in the supervisor's bounds (the same sets)
        m = max(len(e.modes) for e in ests)
        self._rows = np.zeros((n, m), dtype=np.int64)
        for i, e in enumerate(ests):
            self._rows[i, : len(e.modes)] = [self.sup.estimates[i].index(q) for q in e.modes]
        dyn = [scene.ego, *(a.dynamics for a in scene.agents)]
        self._vmin = np.array([d.vmin for d in dyn])
        self._vmax = np.array([d.vmax for d in dyn])
        self._slack = kernel_tolerances(*dyn)[2:]
        self.monitor = monitor
        self._mon = EstimateMonitor(scene) if monitor else None
        self.ego_vmax = float(ego_vmax)
        self.full = frozenset((*MODES, ENVELOPE))
        self._full_row = np.array([self.sup.estimate_index([self.full] * scene.n_agents)], dtype=np.int64)[0]
        self._init_row = self.sup.estimate_index(scene.initial_estimate)
        self.keep_clear = bool(keep_clear)
        self.horizon = float(scene.horizon)
        self._kc = self.sup.kernel_arrays()
        kc = self._kc
        self._dk = (kc["e"], kc["tol"], kc["zones"], float(scene.dt), kc["kind"], kc["horizon_steps"],
                    kc["resolution"])
        self._est_of: dict[bytes, tuple[frozenset[str], ...]] = {}  # estimate rows -> joint estimate
        self._nz = len(self.sup.zones)
        nz = self._nz
        # t_in0, t_out0 (initial-estimate windows), then the decision kernels' act, lo, hi, fl
        self._scratch = (np.empty(nz), np.empty(nz), np.empty(nz, dtype=np.bool_),
                         np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64),
                         np.empty(nz, dtype=np.int64))
        self.reset()

    def reset(self) -> None:
        for o in self._online:
            o.reset()
        n = self.scene.n_agents
        self.flags = np.zeros(n, dtype=bool)
        self.flag_times: list[float | None] = [None] * n
        self.flag_captured: list[bool | None] = [None] * n
        self.k = 0
        self._prev_x: np.ndarray | None = None
        self._prev_est: tuple[frozenset[str], ...] | None = None
        self._prev_idx: np.ndarray | None = None
        self._prev_u = 0.0
        if self._mon is not None:
            self._mon.reset()
        self.capped = 0
        self.delta = 0.0
        self.max_delta = 0.0
        self.gap_exceeded = 0
        self.keep_clear_steps = 0
        self.guard_steps = 0

    def _estimate(self, x: np.ndarray) -> np.ndarray:
        """Feed the foes' speeds to the detection rules (Def. 10); estimator mode per foe.

        One batch of N: the rule's events and the estimator's transition table directly
        (``OnlineEstimate.update`` without its per-call checks: the rule is the scene's own and
        returns valid event indices)."""
        v = x[3::2]
        if len(self._online) == 1:
            o = self._online[0]
            o.indices = o.estimator.transition_table[o.indices, o.rule.events(v)]
            return o.indices
        return np.array([int(o.update(v[i : i + 1])[0]) for i, o in enumerate(self._online)])

    def _checked(self, x: np.ndarray) -> np.ndarray:
        """The measured state, finite, speeds clipped to the vehicles' ranges within the kernels'
        slack (as ``PlanSupervisor`` validates), else ``StateError``."""
        if x.shape != (self.scene.state_dim,):
            raise field_error(StateError, "x_measured", f"must have {self.scene.state_dim} entries", x.shape)
        c = _clip_state(x, self._vmin, self._vmax, self._slack)
        if c >= 0:
            if c % 2 == 0 or not np.isfinite(x[c]):
                raise field_error(StateError, f"x_measured[{c}]", "must be finite", float(x[c]))
            j = c // 2
            raise field_error(StateError, f"x_measured[{c}]",
                              f"speed must be in [{self._vmin[j]}, {self._vmax[j]}]", float(x[c]))
        return x

    def windows(self, rows: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-zone windows ``(t_in, t_out)`` for the supervisor's estimate rows ``rows`` at the
        (validated) state ``x``, with the keep-clear windows (class docstring)."""
        t_in, t_out = np.empty(self._nz), np.empty(self._nz)
        if _keep_clear_windows(self._kc["agents"], self._kc["zone_agent"], self._kc["zones"],
                               self._kc["acc"], np.asarray(rows, dtype=np.int64), self._init_row, x,
                               self.horizon, self.keep_clear, t_in, t_out, *self._scratch[:2]):
            self.keep_clear_steps += 1
        return t_in, t_out

    def _decide(self, t_in: np.ndarray, t_out: np.ndarray, x: np.ndarray, u_desired: float) -> Any:
        """The decision with the stop guard (class docstring), one numba call."""
        ul, uh = self.sup.u_bounds
        ud = float(u_desired)
        if not ul <= ud <= uh:
            raise field_error(StateError, "u_desired", f"must be in [{ul}, {uh}]", ud)
        e, tol, zones, dt, kind, steps, res = self._dk
        u, o, m, guarded = _guarded_decision(e, tol, zones, t_in, t_out, float(x[0]), float(x[1]), ud, dt,
                                             kind, steps, res, *self._scratch[2:], STOP_GUARD)
        if guarded:
            self.guard_steps += 1
        return PlanDecision(float(u), bool(o), float(m))

    def step(self, x: np.ndarray, u_desired: float) -> Any:
        x = np.array(x, dtype=float)
        if self._prev_x is not None:  # SUMO's ego displacement against the model's (exact but at stops)
            v0, u0, dt = float(self._prev_x[1]), self._prev_u, self.scene.dt
            model_dp = v0 * dt + 0.5 * u0 * dt * dt if v0 + u0 * dt >= 0 else v0 * v0 / (2.0 * -u0)
            self.delta += (float(x[0]) - float(self._prev_x[0])) - model_dp
            self.max_delta = max(self.max_delta, self.delta)
            if self.delta > self.gap:
                self.gap_exceeded += 1
        x_sumo = x.copy()
        x[0] -= self.delta
        x = self._checked(x)
        if self._mon is not None:
            bad = self._mon.update_rows(x[3::2])
            if self._prev_idx is not None:
                new = ~self.flags & bad[self._prev_idx, self._agents]
                if new.any():
                    for i in np.flatnonzero(new):
                        self.flags[i] = True
                        self.flag_times[i] = self.k * self.scene.dt
        idx = self._estimate(x)
        self._prev_idx = idx
        rows = self._rows[self._agents, idx]
        flagged = bool(self.flags.any())
        if flagged:
            rows = np.where(self.flags, self._full_row, rows)
        key = rows.tobytes()
        est = self._est_of.get(key)
        if est is None:
            est = self._est_of[key] = tuple(self.sup.estimates[i][r] for i, r in enumerate(rows))
        t_in, t_out = self.windows(rows, x)
        d = self._decide(t_in, t_out, x, u_desired)
        inside = d.margin < 0.0
        if flagged:
            for i in np.flatnonzero(self.flags):
                if self.flag_captured[i] is None:
                    self.flag_captured[i] = inside
        u = d.u
        cap = (self.ego_vmax - float(x[1])) / self.scene.dt
        if u > cap:  # emulate the model's speed saturation at vmax (SUMO would exceed it)
            u = cap
            self.capped += 1
        self._prev_x, self._prev_est, self._prev_u = x_sumo, est, u
        self.k += 1
        return _Step(u, d.overridden, est, inside, d.margin, self.flags.copy(), self.delta)


@njit(cache=True)
def _clip_state(x, vmin, vmax, slack):
    """Clip the speeds of ``x`` to ``[vmin, vmax]`` in place; -1, or the first bad column
    (not finite, or a speed beyond its range by more than its slack)."""
    for c in range(x.shape[0]):
        if not math.isfinite(x[c]):
            return c
    for j in range(vmin.shape[0]):
        v = x[2 * j + 1]
        if v < vmin[j] - slack[j] or v > vmax[j] + slack[j]:
            return 2 * j + 1
        x[2 * j + 1] = min(max(v, vmin[j]), vmax[j])
    return -1


@njit(cache=False)  # calls plans' kernels (see _band_test)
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


@njit(cache=False)  # calls plans' kernels (see _band_test)
def _guarded_decision(e, tol, zones, t_in, t_out, p, v, ud, dt, kind, S, res, act, lo, hi, fl,
                      guard):
    """``(u, overridden, margin, guarded)``: the decision of ``PlanSupervisor.decide_windows``
    with the AFTER constraints tested ``guard`` ahead of the ego; if no input passes that (margin
    < 0), full braking if it passes the plain test, else the plain decision (``guarded``: the
    guarded test failed)."""
    u, o = decide_kernel(e, tol, zones, t_in, t_out, p, v, p + guard, v, ud, dt, kind, S, res,
                         act, lo, hi, fl)
    m = margin_kernel(e, tol, zones, t_in, t_out, p, v, p + guard, v, u, dt, kind, S, act, lo,
                      hi, fl)
    if m >= 0.0:
        return u, o, m, False
    ul = e[5]
    u2, o2 = decide_kernel(e, tol, zones, t_in, t_out, p, v, p, v, ul, dt, kind, S, res, act,
                           lo, hi, fl)
    m2 = margin_kernel(e, tol, zones, t_in, t_out, p, v, p, v, u2, dt, kind, S, act, lo, hi, fl)
    if not o2 and m2 >= 0.0:
        return ul, ul != ud, m2, True
    u, o = decide_kernel(e, tol, zones, t_in, t_out, p, v, p, v, ud, dt, kind, S, res, act, lo,
                         hi, fl)
    m = margin_kernel(e, tol, zones, t_in, t_out, p, v, p, v, u, dt, kind, S, act, lo, hi, fl)
    return u, o, m, True


@dataclass(frozen=True)
class _Step:
    u: float
    overridden: bool
    estimate: tuple[frozenset[str], ...]
    in_capture: bool
    margin: float
    flags: np.ndarray
    delta: float


@functools.lru_cache(maxsize=4)
def fourway_setup(dt: float = 0.1, window: float = 0.5) -> FourwaySetup:
    """The four-way SUMO scene at step ``dt`` with detection window ``window`` (cached per process)."""
    paths = load_paths()
    vt = read_vtypes(ROUTE_FILE)
    ego_t = vt["ego"]
    foes = [vt[k] for k in FOE_TYPES]
    zones, cals = [], []
    for route in FOE_ROUTES:
        path = paths[route]
        c = calibrate(foes, lane_speed=_route_speed(route))
        cals.append(c)
        z = conflict_zone(paths[EGO_ROUTE], path, (ego_t.length, ego_t.width), (c.length, c.width))
        if z is None:
            raise ModelError(f"route {route}: does not meet the ego's route")
        zones.append(z)
    driver = NominalDriver()
    u_bounds = (driver.u_low, driver.u_high)
    ego_vmax = 25.0
    gap = 2.0 * stop_overshoot(driver.u_low, dt)  # two standstills' worth (FallbackController)
    zones = [Zone(ego=(z.ego[0] - gap, z.ego[1]), agent=z.agent, radius=z.radius,
                  chord_margin=z.chord_margin) for z in zones]
    return FourwaySetup(
        dt=float(dt), paths=paths, zones=tuple(zones), calibration=tuple(cals),
        speed_factors={k: vt[k].speedFactor for k in FOE_TYPES}, driver=driver, ego_vmax=ego_vmax,
        window=float(window), gap=gap,
        scene=build_scene(zones, cals, dt, window, ego_vmax, u_bounds, estimation=True),
        unaware_scene=build_scene(zones, cals, dt, window, ego_vmax, u_bounds, estimation=False),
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


def violations(record: Any, setup: FourwaySetup) -> dict[str, np.ndarray]:
    """Steps where SUMO's foes left the calibrated model in ``record`` (module docstring).

    Replays the recorded speeds through :class:`EstimateMonitor`. Returns ``steps`` (N,) failing
    the test of the estimate in force (the initial one, ``{go, yield}``, when the record has no
    estimates), ``hull_steps`` (N,) failing even ``{go, yield}`` (every mode), ``open_steps``
    (N,) estimate failures while the conflict was open (the ego not yet past that foe's zone and
    the foe not past its own), ``flagged`` (N,) whether the controller's monitor flagged the foe,
    and ``mask`` (steps, N) of the estimate failures.
    """
    n = len(FOE_ROUTES)
    k = len(record.u)
    x = record.x
    both = frozenset(MODES)
    mon = EstimateMonitor(setup.scene)
    mask = np.zeros((k, n), dtype=bool)
    hull = np.zeros((k, n), dtype=bool)
    for j in range(k + 1):
        bad = mon.update(x[j, 3::2], j * record.dt)
        if j == 0:
            continue
        e = record.estimate[j - 1]
        for i in range(n):
            mask[j - 1, i] = bad[both if e is None else e[i]][i]
            hull[j - 1, i] = bad[both][i]
    alive = record.present[:k] & record.present[1 : k + 1]
    mask &= alive
    hull &= alive
    open_ = np.stack([(x[:k, 0] < z.ego[1]) & (x[:k, 2 * i + 2] < z.agent[1])
                      for i, z in enumerate(setup.zones)], axis=1)
    flagged = np.zeros(n, dtype=bool)
    last = next((e for e in reversed(record.extra) if e and "flags" in e), None)
    if last is not None:
        flagged = np.asarray(last["flags"], dtype=bool)
    return {"steps": mask.sum(axis=0), "hull_steps": hull.sum(axis=0),
            "open_steps": (mask & open_).sum(axis=0), "flagged": flagged, "mask": mask}
