"""``SafetyShield``: hmhs's least-restrictive supervision around a highway-env environment.

Each policy step the shield

1. observes the other vehicles (:meth:`SafetyShield._road_vehicles`, the one place it reads
   them): by default only their position, speed, heading, size and whether they crashed, with
   the map; each vehicle's route is a hidden mode, estimated by :class:`.intent.RouteEstimator`,
   and the vehicle is one hypothesis per route still possible (``ShieldSettings.intent``:
   ``"oracle"`` reads the route from the simulator instead, ``"worst-case"`` does not estimate).
   The controlled vehicle's path is its route fixed at reset; vehicles are tracked by identity
   as they come and go;
2. maps every hypothesis whose path meets the ego's to an agent with conflict zones from the lane
   geometry (:mod:`.geometry`), except a vehicle that has been *behind* the ego on a lane of the
   ego's path (a follower, for the rest of the episode, also after the paths part: the order on
   a shared lane cannot change by the ego's choice, and highway-env's IDM keeps the follower
   behind; a crash by it is reported as "not modelled: follower");
3. gives each agent the acceleration band of the environment's own driver model
   (:mod:`.calibration`) and computes its occupancy window of each zone (:mod:`.plans`);
4. accepts the agent's action iff one of its plans "this action for one period, then go for ``m``
   periods, then brake for ever" (``m = 0 .. go_periods``) or "..., then go for ever" is
   feasible against every window, simulated with the environment's own low-level controller
   (:mod:`.plans`: exact in highway-env's sampled time, closed under tails, so an admissible
   action exists at the next step whenever one exists now and the model holds), and
   otherwise applies the admissible action nearest to it (discrete meta-actions: by the mean
   acceleration the controller would produce over the period; continuous: nearest on a grid).
   Vehicles the environment may add later (:class:`.calibration.SpawnModel`) are *potential
   agents*: one per spawn route, at the furthest spawn point with the largest spawn speed, able
   to appear at the end of the current period (``IntersectionEnv.step`` spawns after the
   simulation), so its window of each zone is ``[T + t_in, inf)``, ``t_in`` the earliest arrival
   from there (:func:`.plans.agent_windows`). The window is the same at every step, so a later
   one lies inside the earlier one shifted by ``T``, and a vehicle that does appear (at or
   behind that point, no faster) has a window inside it: recursive feasibility is kept. Since
   these windows never close, no plan may leave the ego stopped inside a zone a new vehicle can
   reach: it stops before the junction or commits and clears it (the *go* plan) in time;
5. after the step, checks every modelled agent against the model (speed band, position inside the
   envelope predicted from the previous step, lateral offset and heading within the zone margins)
   and records the violations: they explain a crash the shield could not prevent.

The supervisor's period is the policy period ``T = simulation_frequency / policy_frequency``
substeps; the meta-action's target speed and the continuous action's acceleration are set at the
first substep and held (``AbstractEnv._simulate``); the ego's realised acceleration is therefore
not the mean acceleration the action is ranked by: the plans use the realised speeds exactly.

``info["shield"]`` holds ``overridden``, the desired and the applied action, ``margin`` (seconds
of slack of the best feasible plan of the applied action; ``inf`` when no zone is entered),
``admissible`` (False when no action was admissible: the state was in the capture set),
``agents`` (per modelled vehicle: its band and estimate), and the model violations of the step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from hmhs.errors import ConfigError, field_error
from hmhs.integrations.gymnasium.calibration import (
    DriverBand,
    canonical_route,
    driver_band,
    spawn_model,
)
from hmhs.integrations.gymnasium.geometry import (
    LaneMatcher,
    Path,
    ZoneMargins,
    conflict_boxes,
    footprint_extent,
)
from hmhs.integrations.gymnasium.intent import RouteEstimator, full_routes, route_key
from hmhs.integrations.gymnasium.plans import (
    AccelerationEgo,
    MetaActionEgo,
    agent_envelope,
    agent_windows,
    plan_positions,
    plans_feasible,
)
from hmhs.integrations.gymnasium.settings import ShieldSettings

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    # a ModuleNotFoundError naming the missing engine, so that callers can tell "extra absent"
    # from a broken hmhs module (the docs' name check skips on it)
    raise ModuleNotFoundError("hmhs.integrations.gymnasium needs the 'gym' extra: "
                              "pip install 'hmhs[gym]'", name=exc.name or "gymnasium") from exc


def _scaled(band: DriverBand, k: float) -> DriverBand:
    """``band`` with its accelerations times ``k`` (``ShieldSettings.band_scale``: 1 is the model)."""
    return band if k == 1.0 else DriverBand(a_lo=k * band.a_lo, a_hi=k * band.a_hi, vmax=band.vmax)


@lru_cache(maxsize=512)
def _boxes(ego: Path, agent: Path, margins: ZoneMargins, ego_dims: tuple, agent_dims: tuple) -> np.ndarray:
    # Path equality is by lane ids (the lanes of one road network); cached per process.
    return conflict_boxes(ego, agent, margins, ego_dims=ego_dims, agent_dims=agent_dims)


def _relevant(boxes, t_in, t_out, owner):
    """The zones that can change a verdict of :func:`.plans.plans_feasible` (an exact reduction).

    A zone whose window is empty (``t_in = inf``: passed, or never reached) conflicts with no
    plan and has infinite slack, and an identical zone with the same window twice says nothing
    more; both are dropped, except for agents with shared zones, whose merge zones take part in
    the "passed the merge first" rule.
    """
    if boxes.shape[0] == 0:
        return boxes, t_in, t_out, owner
    special = np.isin(owner, np.unique(owner[boxes[:, 4] > 0.5]))
    keep = special | np.isfinite(t_in)
    rows = np.column_stack([boxes[:, :4], t_in, t_out])
    plain = keep & ~special
    if plain.any():
        # keep the first of identical rows (float equality, as np.unique(axis=0) compares them)
        seen = set()
        for i, row in zip(np.nonzero(plain)[0].tolist(), rows[plain].tolist(), strict=True):
            key = tuple(row)
            if key in seen:
                keep[i] = False
            else:
                seen.add(key)
    return boxes[keep], t_in[keep], t_out[keep], owner[keep]


@dataclass
class RouteHypothesis:
    """One route the agent may follow: its path, zones and the agent's coordinate on it."""

    path: Path
    boxes: np.ndarray
    key: tuple = ()
    hint: int = 0
    s: float = 0.0
    s_max: float = -np.inf


@dataclass
class TrackedAgent:
    """One other vehicle as the shield tracks it (:meth:`SafetyShield.tracked_agents`).

    ``band`` is its acceleration band, ``hyps`` its route hypotheses (``RouteHypothesis``) and
    ``active`` the indices of those still possible, ``v`` its observed speed, ``estimate`` its
    regulation modes, ``modelled`` whether it is inside the model (and so supervised against),
    ``violations`` the model violations recorded while it was.
    """

    vehicle: object
    band: DriverBand
    hyps: list
    estimator: RouteEstimator | None = None
    active: tuple = (0,)
    v: float = 0.0
    estimate: frozenset = frozenset()
    modelled: bool = False
    follower: bool = False
    seen: bool = False
    violations: list = field(default_factory=list)

    @property
    def current(self) -> list:
        """The hypotheses still possible (the oracle's one route, or the estimate)."""
        return [self.hyps[i] for i in self.active]

    @property
    def s(self) -> float:
        return self.current[0].s


class SafetyShield(gymnasium.Wrapper):
    """Filter an agent's actions in a highway-env intersection with hmhs's supervisor.

    Parameters
    ----------
    env : gymnasium.Env
        A highway-env intersection (``intersection-v2``, the version highway-env recommends;
        ``intersection-v0`` and ``-v1`` too) with one controlled vehicle
        and a longitudinal action space: ``DiscreteMetaAction`` (``longitudinal=True``,
        ``lateral=False``) or ``ContinuousAction`` (``longitudinal=True``, ``lateral=False``).
    settings : ShieldSettings, optional
        Model allowances.

    Examples
    --------
    >>> import gymnasium as gym, highway_env
    >>> env = SafetyShield(gym.make("intersection-v2"))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(2)  # FASTER
    >>> sorted(info["shield"])
    ['admissible', 'agents', 'applied', 'desired', 'ego_s', 'margin', 'overridden', 'violations']
    """

    MODES = ("free", "follow", "yield")

    def __init__(
        self, env: gymnasium.Env, settings: ShieldSettings | None = None, *, enforce: bool = True
    ) -> None:
        super().__init__(env)
        self.settings = settings or ShieldSettings()
        self.enforce = bool(enforce)
        self._agents: dict[int, TrackedAgent] = {}
        self._ego_path: Path | None = None
        self._ego_hint = 0
        self._ego_s = 0.0
        self._model: MetaActionEgo | AccelerationEgo | None = None
        self._matcher: LaneMatcher | None = None

    # ------------------------------------------------------------------ set-up
    def ego_action_model(self) -> MetaActionEgo | AccelerationEgo:
        """The ego's action model for the env's action type (called at every reset; a subclass
        that supports fewer action types narrows it)."""
        u = self.env.unwrapped
        cfg = u.config
        n = int(cfg["simulation_frequency"] // cfg["policy_frequency"])
        h = 1.0 / cfg["simulation_frequency"]
        at = u.action_type
        name = type(at).__name__
        if getattr(at, "lateral", False) or not getattr(at, "longitudinal", True):
            raise field_error(
                ConfigError, "env.action", "must be longitudinal only (lateral=False)", cfg["action"]
            )
        if name == "DiscreteMetaAction":
            ego = u.vehicle
            return MetaActionEgo(tuple(float(x) for x in ego.target_speeds), 1.0 / float(ego.KP_A), h, n)
        if name == "ContinuousAction":
            if getattr(at, "dynamical", False):
                raise field_error(ConfigError, "env.action.dynamical",
                                  "must be False (the shield models the kinematic vehicle)", True)
            lo, hi = at.acceleration_range
            return AccelerationEgo(float(lo), float(hi), self.settings.v_go, h, n)
        raise field_error(
            ConfigError, "env.action.type", "must be DiscreteMetaAction or ContinuousAction", name
        )

    def _ego_route(self, ego) -> list:
        """The ego's route: its own plan, or (a kinematic vehicle without steering, which has no
        plan) the lanes to ``config["destination"]``, which must then be straight ahead."""
        u = self.env.unwrapped
        route = getattr(ego, "route", None)
        if route:
            return route
        dest = u.config.get("destination")
        net = u.road.network
        nodes = net.shortest_path(ego.lane_index[1], dest) if dest else []
        route = [ego.lane_index] + [(a, b, 0) for a, b in zip(nodes[:-1], nodes[1:], strict=False)]
        lanes = [net.get_lane(r) for r in route]
        heads = [lane.heading_at(0.0) for lane in lanes] + [lanes[-1].heading_at(lanes[-1].length)]
        if any(np.isfinite(getattr(lane, "radius", np.inf)) for lane in lanes) or np.ptp(heads) > 1e-9:
            raise field_error(ConfigError, "env.config.destination",
                              "must lie straight ahead of the ego when its action does not steer", dest)
        return route

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        u = self.env.unwrapped
        if len(u.controlled_vehicles) != 1:
            raise field_error(ConfigError, "env.controlled_vehicles", "must be 1", len(u.controlled_vehicles))
        self._model = self.ego_action_model()
        ego = u.vehicle
        self._ego_path = Path.from_route(u.road.network, self._ego_route(ego))
        self._ego_hint = 0
        self._agents = {}
        if self.settings.intent != "oracle":
            from highway_env import utils

            routes = full_routes(u.road.network)
            self._routes = (routes, tuple(Path.from_route(u.road.network, list(r)) for r in routes))
            self._driver_cls = utils.class_from_path(u.config["other_vehicles_type"])
        sigmas = self.settings.spawn_sigmas
        self._spawn = None if sigmas is None else spawn_model(self.env, sigmas)
        self._potential = self._potential_agents(ego)
        self._spawn_violations = []
        self._started = False
        self._before_step = {}
        self._last_violations = []
        self._earlier_violations = []
        self._admissible = True
        self.decision_seconds = self.env_seconds = self.decision_cpu = self.env_cpu = 0.0
        self._observe()
        self._started = True
        info = dict(info)
        info["shield"] = self.decision_record(None, None, False, True, np.inf, [])
        return obs, info

    # ------------------------------------------------------------- observation
    def _road_vehicles(self) -> list:
        """The other vehicles as the shield sees them (the one place it reads the road's vehicles)."""
        u = self.env.unwrapped
        return [v for v in u.road.vehicles if v is not u.vehicle]

    def lane_index(self, v) -> tuple:
        """The lane a vehicle is on: the oracle reads it, otherwise map matching of the observed pose."""
        if self.settings.intent == "oracle":
            return v.lane_index
        network = self.env.unwrapped.road.network
        matcher = self._matcher
        if matcher is None or matcher.network is not network:  # a new road at every reset
            matcher = self._matcher = LaneMatcher(network)
        return matcher.closest(v.position, v.heading)

    def _new_agent(self, v, dims) -> TrackedAgent:
        road = self.env.unwrapped.road
        st = self.settings
        vdims = (float(v.LENGTH), float(v.WIDTH))
        if st.intent == "oracle":
            path = Path.from_route(road.network, canonical_route(v))
            boxes = _boxes(self._ego_path, path, st.margins, dims, vdims)
            return TrackedAgent(v, _scaled(driver_band(v, path), st.band_scale),
                                [RouteHypothesis(path, boxes)], estimate=frozenset(self.MODES))
        routes, paths = self._routes
        hyps = [
            RouteHypothesis(p, _boxes(self._ego_path, p, st.margins, dims, vdims), route_key(r))
            for r, p in zip(routes, paths, strict=True)
        ]
        # the band of the environment's driver class (model parameters, not the vehicle's state)
        band = _scaled(self._driver_class_band(float(v.speed)), st.band_scale)
        est = RouteEstimator(routes, paths, st.margins, st.intent_margin,
                             narrow=st.intent == "estimated", dims=vdims)
        return TrackedAgent(v, band, hyps, est, estimate=frozenset(self.MODES))

    def _driver_class_band(self, speed: float) -> DriverBand:
        cls = self._driver_cls
        limits = [float(lane.speed_limit) for p in self._routes[1] for lane in p.lanes
                  if getattr(lane, "speed_limit", None) is not None]
        return DriverBand(a_lo=-float(cls.ACC_MAX), a_hi=min(float(cls.ACC_MAX), float(cls.COMFORT_ACC_MAX)),
                          vmax=max(limits + [speed]))

    def _observe(self) -> None:
        u = self.env.unwrapped
        ego = u.vehicle
        s0, _, self._ego_hint = self._ego_path.locate(ego.position, self._ego_hint)
        self._ego_s = s0
        dims = (float(ego.LENGTH), float(ego.WIDTH))
        seen = set()
        ego_lanes = {lid[:2]: j for j, lid in enumerate(self._ego_path.lane_ids)}
        for v in self._road_vehicles():
            key = id(v)
            seen.add(key)
            ag = self._agents.get(key)
            new = ag is None or ag.vehicle is not v
            if new:
                ag = self._new_agent(v, dims)
                self._agents[key] = ag
            if ag.estimator is None:
                h = ag.hyps[0]
                h.s, _, h.hint = h.path.locate(v.position, h.hint)
                h.s_max = max(h.s_max, h.s)
            else:
                ag.active = tuple(sorted(ag.estimator.update(
                    v.position, float(v.heading), speed=float(v.speed), crashed=bool(v.crashed))))
                for i in ag.active:
                    h = ag.hyps[i]
                    h.s, h.hint = ag.estimator.s[i], ag.estimator.hints[i]
                    h.s_max = max(h.s_max, h.s)
            if new and self._started and self._spawn is not None:
                self._check_spawn(ag, v)
            if np.isfinite(ag.current[0].s_max) and self.period is not None and ag.seen:
                ag.estimate = self._estimate((float(v.speed) - ag.v) / self.period)
            ag.seen = True
            ag.v = float(v.speed)
            # once behind the ego on its path, always a follower: after the paths part (one goes
            # straight, the other turns) the conflict zones near the parting point stay, and
            # modelling the vehicle only then would find the ego's state already captured
            ag.follower = ag.follower or self._follower(v, ego, ego_lanes)
            ag.modelled = any(h.boxes.shape[0] > 0 for h in ag.current) and not ag.follower
        for key in [k for k in self._agents if k not in seen]:
            del self._agents[key]

    def _potential_agents(self, ego) -> list[tuple[tuple, np.ndarray, np.ndarray]]:
        """Spawn lane, zones and window entries ``T + t_in`` of the potential agents (module docstring)."""
        sp = self._spawn
        if sp is None:
            return []
        st = self.settings
        road = self.env.unwrapped.road
        dims = (float(ego.LENGTH), float(ego.WIDTH))
        T = self.period
        out = []
        for route in sp.routes:
            path = Path.from_route(road.network, list(route))
            b = _boxes(self._ego_path, path, st.margins, dims, sp.dims)
            if b.shape[0] == 0:
                continue
            band = _scaled(sp.band, st.band_scale)
            t_in, _ = agent_windows(
                sp.s_max, sp.v_max, band.vmax, band.a_lo, band.a_hi, b[:, 2], b[:, 3] + st.reverse,
                st.rho_agent, st.eps_agent * st.band_scale,
            )
            out.append((route[0], b, T + t_in))
        return out

    def _potential_follows(self, lane: tuple, ego_lanes: dict) -> bool:
        """Whether a vehicle appearing on ``lane`` would be behind the ego on the ego's path."""
        j = ego_lanes.get(lane[:2])
        if j is None:
            return False
        if j != self._ego_hint:
            return j < self._ego_hint
        ego = self.env.unwrapped.vehicle
        ego_lon = self._ego_path.lanes[j].local_coordinates(ego.position)[0]
        # the whole new body behind the whole ego body
        return ego_lon - self._spawn.s_max > (float(ego.LENGTH) + self._spawn.dims[0]) / 2

    def _check_spawn(self, ag: TrackedAgent, v) -> None:
        """Monitor: a vehicle that appeared after reset must fit the spawn model."""
        index = self.lane_index(v)
        lon = self.env.unwrapped.road.network.get_lane(index).local_coordinates(v.position)[0]
        if not self._spawn.contains(index, lon, float(v.speed)):
            what = [
                f"appeared outside the spawn model: lane {index[:2]}, s {lon:.3f} "
                f"(<= {self._spawn.s_max:.3f}), speed {float(v.speed):.3f} (<= {self._spawn.v_max:.3f})"
            ]
            ag.violations.append(what)
            self._spawn_violations.append({"vehicle": id(v), "what": what})

    @staticmethod
    def _estimate(mean_accel: float) -> frozenset:
        """Modes that, held for the whole period, could produce the observed mean acceleration.

        free driving: ``[0, a_hi]`` (below the target speed the IDM free term is >= 0); yielding:
        ``[-ACC_MAX, 0]``; following a leader: the whole band. The regulation re-decides yielding
        several times per period, so every mode is reachable from every estimate (Lemma 1):
        the estimate informs, the supervision uses the band of all modes.
        """
        modes = {"follow"}
        if mean_accel >= -1e-9:
            modes.add("free")
        if mean_accel <= 1e-9:
            modes.add("yield")
        return frozenset(modes)

    @property
    def period(self) -> float | None:
        """The decision period [s] (None before the first reset)."""
        return None if self._model is None else self._model.n * self._model.h

    # A shield that decides differently on the same observation (``RssShield``) reads the
    # observation through these and overrides :meth:`decide` and :meth:`decision_record`.
    @property
    def ego_model(self) -> MetaActionEgo | AccelerationEgo | None:
        """The ego's action model of this episode (:meth:`ego_action_model`; None before reset)."""
        return self._model

    @property
    def ego_progress(self) -> tuple[Path | None, float, int]:
        """The ego's route path, its coordinate on it [m] and the index of its current lane."""
        return self._ego_path, float(self._ego_s), self._ego_hint

    def tracked_agents(self) -> list[TrackedAgent]:
        """Every other vehicle tracked at the last observation, modelled or not."""
        return list(self._agents.values())

    def tracked(self, vehicle: object) -> TrackedAgent | None:
        """The tracked record of ``vehicle`` (None if it is not, or no longer, tracked)."""
        ag = self._agents.get(id(vehicle))
        return None if ag is None or ag.vehicle is not vehicle else ag

    def record_applied(self, v0: float, speeds: np.ndarray) -> None:
        """Record the speeds the applied action gives over the next period (from ``v0``), which the
        monitor checks the ego's motion against after the step; :meth:`decide` must call it."""
        self._last_plan = (v0, speeds)

    def _follower(self, v, ego, ego_lanes) -> bool:
        j = ego_lanes.get(self.lane_index(v)[:2])
        if j is None:
            return False
        if j < self._ego_hint:
            return True
        if j > self._ego_hint:
            return False
        lane = self._ego_path.lanes[j]
        return lane.local_coordinates(v.position)[0] < lane.local_coordinates(ego.position)[0]

    def _windows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Zones of the modelled agents, their windows and owners (agent number per zone)."""
        st = self.settings
        boxes, tin, tout, owner = [], [], [], []
        hyps = [(ag, h) for ag in self._agents.values() if ag.modelled for h in ag.current]
        # the windows of every moving hypothesis in one call of the (elementwise) kernel
        moving = [(ag, h) for ag, h in hyps if not ag.vehicle.crashed]
        if moving:
            sizes = [h.boxes.shape[0] for _, h in moving]
            b_all = np.concatenate([h.boxes for _, h in moving])
            ahi_all = b_all[:, 3] + st.reverse
            rep = lambda x: np.repeat(np.array(x, dtype=float), sizes)  # noqa: E731
            tin_all, tout_all = agent_windows(
                rep([h.s for _, h in moving]),
                rep([ag.v for ag, _ in moving]),
                rep([ag.band.vmax for ag, _ in moving]),
                rep([ag.band.a_lo for ag, _ in moving]),
                rep([ag.band.a_hi for ag, _ in moving]),
                b_all[:, 2],
                ahi_all,
                st.rho_agent,
                st.eps_agent * st.band_scale,  # the band ablation keeps the exit shift (plans.py)
            )
            past = rep([h.s_max for _, h in moving]) - st.reverse > ahi_all
            tin_all[past] = np.inf
            tout_all[past] = -np.inf
            cuts = np.cumsum(sizes)[:-1]
            windows = zip(np.split(tin_all, cuts), np.split(tout_all, cuts), strict=True)
            moving_win = dict(zip((id(h) for _, h in moving), windows, strict=True))
        for g, (ag, h) in enumerate(hyps):
            b = h.boxes
            if ag.vehicle.crashed:
                # a crashed vehicle brakes with a = -v (Euler: it covers at most v more metres)
                # and stays: an obstacle on [s - reverse, s + v] for ever
                ahi = b[:, 3] + st.reverse
                hit = (b[:, 2] <= h.s + max(ag.v, 0.0)) & (ahi >= h.s)
                t_in = np.where(hit, 0.0, np.inf)
                t_out = np.where(hit, np.inf, -np.inf)
            else:
                t_in, t_out = moving_win[id(h)]
            boxes.append(b)
            tin.append(t_in)
            tout.append(t_out)
            owner.append(np.full(b.shape[0], g))
        g = len(boxes)
        ego_lanes = {lid[:2]: j for j, lid in enumerate(self._ego_path.lane_ids)}
        for lane, b, t_in in self._potential:
            if self._potential_follows(lane, ego_lanes):
                continue
            boxes.append(b)
            tin.append(t_in)
            tout.append(np.full(t_in.shape, np.inf))
            owner.append(np.full(b.shape[0], g))
            g += 1
        if not boxes:
            return np.zeros((0, 5)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)
        return np.concatenate(boxes), np.concatenate(tin), np.concatenate(tout), np.concatenate(owner)

    # ---------------------------------------------------------------- decision
    def candidates(self, action) -> tuple[list, np.ndarray, int]:
        """Candidate actions, their ranking accelerations and the index of the desired one."""
        ego = self.env.unwrapped.vehicle
        m = self._model
        if isinstance(m, MetaActionEgo):
            acc = m.accelerations(float(ego.speed), float(ego.target_speed))
            return list(range(len(m.actions))), acc, int(action)
        at = self.env.unwrapped.action_type
        lo, hi = at.acceleration_range
        a_des = float(
            np.interp(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -1, 1), [-1, 1], [lo, hi])
        )
        floor = m.floor(float(ego.speed))
        grid = np.unique(np.concatenate([np.linspace(floor, hi, self.settings.grid), [max(a_des, floor)]]))
        cands = [np.array([np.interp(a, [lo, hi], [-1, 1])], dtype=np.float32) for a in grid]
        return cands, grid, int(np.argmin(np.abs(grid - a_des))) if a_des >= floor else -1

    def _plans(self, accs: np.ndarray):
        """Speeds ``(candidates, plans, K)`` and tails ``(candidates, plans)`` of the plan family."""
        ego = self.env.unwrapped.vehicle
        m = self._model
        v0 = float(ego.speed)
        H = self.settings.horizon
        if isinstance(m, MetaActionEgo):
            # the brake tail bound needs the lowest target reached: len(target_speeds) periods of SLOWER
            cap = H - 1 - len(m.target_speeds)
            go_periods = np.append(np.arange(max(0, min(self.settings.go_periods, cap)) + 1), np.inf)
            sp = m.plan_speeds(v0, float(ego.target_speed), m.actions, go_periods, H)
        else:
            go_periods = np.append(np.arange(min(self.settings.go_periods, H - 1) + 1), np.inf)
            sp = m.plan_speeds(v0, accs, go_periods, H)
        tails = np.where(np.isinf(go_periods)[None, :], np.inf, m.tail(sp[..., -1]))
        return v0, sp, tails

    def decide(self, action):
        """The action to apply for ``action`` now, and the decision record (no env step)."""
        st = self.settings
        boxes, t_in, t_out, owner = _relevant(*self._windows())
        cands, accs, want = self.candidates(action)
        v0, sp, tails = self._plans(accs)
        if st.one_step:  # the ablation without plans: the first period of each action only
            sp, tails = sp[:, :1, : self._model.n], tails[:, :1]
        C, F, K = sp.shape
        ok_p, slack_p = plans_feasible(
            v0, sp.reshape(C * F, K), self._ego_s, self._model.h, boxes, t_in, t_out, st.rho_ego,
            tails.reshape(-1), st.eps_ego, owner, after_horizon=not st.one_step,
        )
        ok_p, slack_p = ok_p.reshape(C, F), slack_p.reshape(C, F)
        ok = ok_p.any(axis=1)
        margin = np.where(ok_p, slack_p, -np.inf).max(axis=1)
        a_des = accs[want] if want >= 0 else None
        if want >= 0 and ok[want]:
            pick, admissible = want, True
        elif ok.any():
            target = a_des if a_des is not None else accs.min()
            idx = np.nonzero(ok)[0]
            pick, admissible = int(idx[np.argmin(np.abs(accs[idx] - target))]), True
        else:
            pick, admissible = int(np.argmin(accs)), False  # strongest braking
        self.record_applied(v0, sp[pick, 0])
        # the accelerations the desired and the applied action command (for |u - u_d|)
        com = self.commanded_accelerations(accs)
        self.last_accelerations = (float(com[want]) if want >= 0 else float("nan"), float(com[pick]))
        return cands[pick], pick != want, admissible, float(margin[pick]) if admissible else -np.inf

    def commanded_accelerations(self, accs: np.ndarray) -> np.ndarray:
        """The acceleration each candidate action commands now (m/s²): for meta-actions the speed
        controller's ``KP_A (v_target - v)`` at the decision (the actions' order of
        :meth:`_candidates`), for continuous actions ``accs`` itself (held for the period)."""
        m = self._model
        if not isinstance(m, MetaActionEgo):
            return np.asarray(accs, dtype=float)
        ego = self.env.unwrapped.vehicle
        v0 = float(ego.speed)
        first = m.speeds(v0, float(ego.target_speed), m.actions, "IDLE", 1)[:, 0]
        return (first - v0) / m.h

    # -------------------------------------------------------------------- step
    def step(self, action):
        t0, c0 = time.perf_counter(), time.process_time()
        applied, overridden, admissible, margin = self.decide(action)
        if not self.enforce:  # observe only: the shield's verdict is recorded, the agent acts
            applied = action
        self.decision_seconds = time.perf_counter() - t0
        self.decision_cpu = time.process_time() - c0
        before = {k: ({i: a.hyps[i].s for i in a.active}, a.v, a.band)
                  for k, a in self._agents.items() if a.modelled}
        self._before_step = {
            k: (a.vehicle, a.modelled, any(h.boxes.shape[0] > 0 for h in a.current), bool(a.vehicle.crashed))
            for k, a in self._agents.items()
        }
        self._admissible = admissible
        ego_before = (self._ego_s,)
        t1, c1 = time.perf_counter(), time.process_time()
        obs, reward, terminated, truncated, info = self.env.step(applied)
        self.env_seconds = time.perf_counter() - t1
        self.env_cpu = time.process_time() - c1
        t2, c2 = time.perf_counter(), time.process_time()
        self._observe()
        self._earlier_violations = self._earlier_violations + self._last_violations
        violations = self._monitor(before, ego_before)
        self._last_violations = violations
        info = dict(info)
        info["shield"] = self.decision_record(action, applied, overridden, admissible, margin, violations)
        self.decision_seconds += time.perf_counter() - t2
        self.decision_cpu += time.process_time() - c2
        return obs, reward, terminated, truncated, info

    def classify_crash(self) -> list[tuple[str, str]]:
        """Why the ego crashed in the last step: one ``(class, detail)`` per crash partner.

        Partners are the crashed vehicles within contact distance of the ego. Classes:
        ``"not modelled: follower"`` (behind the ego on a lane of its path),
        ``"not modelled: no conflict zone"`` (its path never meets the ego's zones),
        ``"not modelled: new"`` (appeared after the decision); for a modelled partner:
        ``"modelled: shield off"`` (the shield only observed), ``"model violation"`` (the monitor
        recorded a violation by it, or by the ego, before the crash step), ``"model violation in
        the crash step"`` (recorded only in the step of the crash, which the impact may have
        caused), ``"no admissible action"`` (no action was admissible at the decision),
        ``"unexplained"`` otherwise.
        """
        u = self.env.unwrapped
        ego = u.vehicle
        if not ego.crashed:
            return []
        out = []
        ego_viol = [w for v in self._earlier_violations if v["vehicle"] == "ego" for w in v["what"]]
        # partners: vehicles crashed in this step (after a crash they brake, the impact pushes them
        # apart: up to several metres from the ego), else any crashed one within contact distance
        reach = float(np.hypot(ego.LENGTH, ego.WIDTH)) + 1.0
        others = self._road_vehicles()
        fresh = [v for v in others if v.crashed
                 and np.linalg.norm(v.position - ego.position) <= 3 * reach
                 and not (id(v) in self._before_step and self._before_step[id(v)][0] is v
                          and self._before_step[id(v)][3])]
        near = [v for v in others if v.crashed
                and np.linalg.norm(v.position - ego.position) <= reach]
        for v in fresh or near:
            prev = self._before_step.get(id(v))
            if prev is None or prev[0] is not v:
                out.append(("not modelled: new", type(v).__name__))
                continue
            _, modelled, has_zone, _ = prev
            if not modelled:
                out.append(("not modelled: follower" if has_zone else "not modelled: no conflict zone", ""))
                continue
            if not self.enforce:
                out.append(("modelled: shield off", ""))
                continue
            ag = self._agents.get(id(v))
            record = ag.violations if ag is not None and ag.vehicle is v else []
            earlier = [w for step in record[:-1] for w in step if w != "crashed"]
            # the crash step's own record (a crashed partner always has one): the impact may have
            # caused it, so it does not count as a violation before the crash, but a crash with
            # it is not one without any sign of the driver leaving the model
            now = [w for w in (record[-1] if record else []) if w != "crashed"]
            if earlier or ego_viol:
                out.append(("model violation", "; ".join(earlier + ego_viol)[:300]))
            elif now:
                out.append(("model violation in the crash step", "; ".join(now)[:300]))
            elif not self._admissible:
                out.append(("no admissible action", ""))
            else:
                out.append(("unexplained", ""))
        return out or [("unexplained", "no crashed vehicle within contact distance")]

    def _monitor(self, before, ego_before) -> list[dict]:
        """Model checks of the last period (module docstring, item 5)."""
        st = self.settings
        m = self._model
        T = m.n * m.h
        out, self._spawn_violations = list(self._spawn_violations), []
        for key, (s_before, v, band) in before.items():
            ag = self._agents.get(key)
            if ag is None:
                continue
            veh = ag.vehicle
            what = []
            if ag.v > band.vmax + st.tol_speed:
                what.append(f"speed {ag.v:.3f} > vmax {band.vmax:.3f}")
            if ag.v > v + band.a_hi * T + st.tol_speed:
                what.append(f"speed rose by {ag.v - v:.3f} > a_hi T = {band.a_hi * T:.3f}")
            # the model holds if it holds on one of the routes still possible (the true one is
            # among them): report the route that fits best, the first one for the oracle
            best = None
            for i in ag.active:
                if i not in s_before:
                    continue
                h = ag.hyps[i]
                found = []
                lo, hi = agent_envelope(s_before[i], v, band.vmax, band.a_lo, band.a_hi, T,
                                        st.rho_agent, st.eps_agent)
                if h.s > float(hi) + 1e-6:
                    found.append(f"ahead of its envelope by {h.s - float(hi):.3f} m")
                if h.s < float(lo) - st.reverse - 1e-6:
                    found.append(f"behind its envelope by {float(lo) - h.s:.3f} m")
                lat_left, lane_heading = h.path.offset_left(veh.position, h.s)
                herr = (veh.heading - lane_heading + np.pi) % (2 * np.pi) - np.pi
                ext_l, ext_r, ext_long = footprint_extent(lat_left, herr, float(veh.LENGTH), float(veh.WIDTH))
                allow_l, allow_r = st.margins.ext_lat_at(h.path, h.s)
                if ext_l > allow_l + 1e-9:
                    found.append(f"footprint {float(ext_l):.3f} m left of its lane > {allow_l:.3f}")
                if ext_r > allow_r + 1e-9:
                    found.append(f"footprint {float(ext_r):.3f} m right of its lane > {allow_r:.3f}")
                if ext_long > st.margins.ext_long + 1e-9:
                    found.append(
                        f"footprint {float(ext_long):.3f} m along its lane > {st.margins.ext_long:.3f}"
                    )
                if best is None or len(found) < len(best):
                    best = found
                if not found:
                    break
            what += best or []
            if veh.crashed:
                what.append("crashed")
            if what:
                ag.violations.append(what)
                out.append({"vehicle": key, "what": what})
        # the ego against the applied plan
        v0, brake = self._last_plan
        lo, hi = plan_positions(v0, brake[None, : m.n], ego_before[0], m.h, st.rho_ego, st.eps_ego)
        if not (lo[0, -1] - 1e-6 <= self._ego_s <= hi[0, -1] + 1e-6):
            out.append(
                {
                    "vehicle": "ego",
                    "what": [f"path coordinate {self._ego_s:.3f} outside [{lo[0, -1]:.3f}, {hi[0, -1]:.3f}]"],
                }
            )
        return out

    def decision_record(self, action, applied, overridden, admissible, margin, violations) -> dict:
        """``info["shield"]`` of a step: the decision, the modelled agents and the violations."""
        agents = {
            k: {
                "s": a.s,
                "v": a.v,
                "band": (a.band.a_lo, a.band.a_hi),
                "vmax": a.band.vmax,
                "estimate": tuple(sorted(a.estimate)),
                "routes": tuple(a.hyps[i].key for i in a.active) if a.estimator is not None else "oracle",
            }
            for k, a in self._agents.items()
            if a.modelled
        }
        return {
            "overridden": bool(overridden),
            "desired": action,
            "applied": applied,
            "admissible": bool(admissible),
            "margin": float(margin),
            "agents": agents,
            "violations": violations,
            "ego_s": self._ego_s,
        }

    # ----------------------------------------------------------- diagnostics
    def modelled(self) -> dict[int, bool]:
        """Whether each current vehicle (by ``id``) is modelled, as of the last observation."""
        return {k: a.modelled for k, a in self._agents.items()}

    def violations_of(self, vehicle: object) -> list:
        """The model violations recorded for ``vehicle`` while it was modelled."""
        ag = self.tracked(vehicle)
        return [] if ag is None else list(ag.violations)
