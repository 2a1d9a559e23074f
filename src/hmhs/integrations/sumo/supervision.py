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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs.errors import ConfigError, ModelError, field_error
from hmhs.integrations.sumo.calibration import FOE_TYPES, AgentCalibration, calibrate, read_vtypes
from hmhs.integrations.sumo.episode import EGO_ROUTE, FOE_ROUTES, NominalDriver
from hmhs.integrations.sumo.network import ROUTE_FILE, RoutePath, Zone, conflict_zone, load_paths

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
    (bands ``scene.accel_bounds[i][q̂]``, the bounds the supervisor uses) in ONE vectorised
    ``advance`` call per step (``ModelMonitor`` holds one band set and would need one call per
    estimate, three times the cost at this step rate). :meth:`update` returns, per estimator
    mode, which foes' last step failed; the caller reads the entry of the estimate in force.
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
        lo = np.array([scene.accel_bounds[0][q][0] for q in self.estimates])
        hi = np.array([scene.accel_bounds[0][q][1] for q in self.estimates])
        self._u = np.concatenate([np.repeat(lo, self.n), np.repeat(hi, self.n)])
        self.speed_error = float(speed_error)
        self.guard = tolerances.guard(float(first.dynamics.vmax), atol=tolerances.EVENT_GUARD)
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None

    def update(self, speeds: np.ndarray, time: float = 0.0) -> dict[frozenset[str], np.ndarray]:
        """Feed the foes' speed readings of one step; per estimate, the foes whose step failed."""
        from hmhs.kinematics import advance

        v = np.asarray(speeds, dtype=float).reshape(self.n)
        prev, self._prev = self._prev, v.copy()
        if prev is None:
            return {q: np.zeros(self.n, dtype=bool) for q in self.estimates}
        dyn, e, m = self.dynamics, self.speed_error, len(self.estimates)
        v_lo = np.clip(prev - e, dyn.vmin, dyn.vmax)
        v_hi = np.clip(prev + e, dyn.vmin, dyn.vmax)
        reach = advance(dyn, 0.0, np.concatenate([v_lo] * m + [v_hi] * m), self._u, self.dt)[1]
        low, high = reach[: m * self.n].reshape(m, self.n), reach[m * self.n :].reshape(m, self.n)
        bad = (v < low - e - self.guard) | (v > high + e + self.guard)
        return {q: bad[j] for j, q in enumerate(self.estimates)}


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
                u_bounds: tuple[float, float], estimation: bool = True) -> Any:
    """The hmhs scene of the four-way SUMO junction (``hmhs.scene.Scene``, N = 3).

    Each foe: modes ``go``, ``yield`` and ``envelope`` (β chosen so that the hull of the three
    bands is the physical envelope; not reachable: ``initial_modes = {go, yield}``, no transition
    into it; used only for flagged foes), the transition ``go -> yield``, the estimator
    ``{go, yield} --y_yield--> {yield}`` plus the estimate ``{go, yield, envelope}``, and the
    moving-average event ``y_yield`` when the average acceleration over the window is below the
    bottom of ``go`` (``β_go − d̄``: in ``go`` the average cannot be lower, Def. 10 (i); the
    scene checks it). ``estimation=False``: no detection (the mode-unaware supervisor).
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
                 dt=dt, window=window, name="sumo-fourway" if estimation else "sumo-fourway-unaware")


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
    """The scene's online controller plus the estimate-aware monitor (module docstring).

    ``step(x, u_desired)`` returns the scene controller's step (``u``, ``overridden``,
    ``estimate``, ``in_capture``, ``margin``) with the flagged foes' estimates replaced by the
    envelope estimate, and ``flags`` (per foe: flagged so far). The applied input is also capped
    so that the ego's speed stays at most ``vmax`` (SUMO does not saturate a vehicle in speed
    mode 0; the model does).

    The ego SUMO moves is the model's ego plus an offset ``Δ >= 0`` that grows only in steps
    where the ego comes to a standstill (:func:`stop_overshoot`). The controller tracks the
    model's ego (``p_model = p_SUMO − Δ``, Δ measured every step from SUMO's displacement
    against the model's for the applied input) and supervises it; the scene's ego zones start
    ``gap`` earlier (:func:`fourway_setup`: two stops' worth), so while ``Δ <= gap`` the real ego
    is in a zone only when the model's ego is in the widened one (sound). ``gap_exceeded``
    counts the steps where ``Δ > gap`` (then no guarantee is claimed).
    """

    def __init__(self, scene: Any, ego_vmax: float, monitor: bool = True, gap: float = 0.0) -> None:
        self.scene = scene
        self.gap = float(gap)
        self.ctl = scene.controller()
        self.sup = scene.supervisor()
        self.monitor = monitor
        self._mon = EstimateMonitor(scene) if monitor else None
        self.ego_vmax = float(ego_vmax)
        self.full = frozenset((*MODES, ENVELOPE))
        self.reset()

    def reset(self) -> None:
        self.ctl.reset()
        n = self.scene.n_agents
        self.flags = np.zeros(n, dtype=bool)
        self.flag_times: list[float | None] = [None] * n
        self.flag_captured: list[bool | None] = [None] * n
        self.k = 0
        self._prev_x: np.ndarray | None = None
        self._prev_est: tuple[frozenset[str], ...] | None = None
        self._prev_u = 0.0
        if self._mon is not None:
            self._mon.reset()
        self.capped = 0
        self.delta = 0.0
        self.max_delta = 0.0
        self.gap_exceeded = 0

    def step(self, x: np.ndarray, u_desired: float) -> Any:
        from hmhs.scene import ControllerStep

        x = np.array(x, dtype=float)
        if self._prev_x is not None:  # SUMO's ego displacement against the model's (exact but at stops)
            v0, u0, dt = self._prev_x[1], self._prev_u, self.scene.dt
            model_dp = v0 * dt + 0.5 * u0 * dt * dt if v0 + u0 * dt >= 0 else v0 * v0 / (2.0 * -u0)
            self.delta += (x[0] - self._prev_x[0]) - model_dp
            self.max_delta = max(self.max_delta, self.delta)
            if self.delta > self.gap:
                self.gap_exceeded += 1
        x_sumo = x.copy()
        x[0] -= self.delta
        if self._mon is not None:
            bad = self._mon.update(x[3::2], self.k * self.scene.dt)
            if self._prev_est is not None:
                for i in range(self.scene.n_agents):
                    if not self.flags[i] and bad[self._prev_est[i]][i]:
                        self.flags[i] = True
                        self.flag_times[i] = self.k * self.scene.dt
        res = self.ctl.step(x, u_desired)
        est = res.estimate
        if self.flags.any():
            est = tuple(self.full if f else q for f, q in zip(self.flags, est, strict=True))
            d = self.sup.decide_full(est, x, u_desired)
            inside = bool(self.sup.capture_set(est).contains(x))
            for i in np.flatnonzero(self.flags):
                if self.flag_captured[i] is None:
                    self.flag_captured[i] = inside
            res = ControllerStep(d.u, d.overridden, est, inside, d.margin)
        u = float(res.u)
        v = float(x[1])
        dt = self.scene.dt
        cap = (self.ego_vmax - v) / dt
        if u > cap:  # emulate the model's speed saturation at vmax (SUMO would exceed it)
            u = cap
            self.capped += 1
        self._prev_x, self._prev_est, self._prev_u = x_sumo, est, u
        self.k += 1
        return _Step(u, res.overridden, est, res.in_capture, res.margin, self.flags.copy(), self.delta)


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
