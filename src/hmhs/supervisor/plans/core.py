"""The plan supervisor, its decisions and its capture sets (``hmhs.supervisor.plans``)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.errors import EstimatorError, ModelError, StateError, field_error
from hmhs.kinematics import (
    LongitudinalDynamics,
    check_accel_bounds,
    check_finite,
    check_interval,
    clip_speed,
    kernel_tolerances,
    speed_error,
)
from hmhs.sets import Set
from hmhs.supervisor.order import SupervisorDecision
from hmhs.supervisor.plans.fast import (
    fast_contains_batch,
    fast_decide_batch,
    fast_decide_core,
    fast_decide_one,
    fast_decide_windows_batch,
    fast_margin,
    fast_work,
)
from hmhs.supervisor.plans.reference import (
    ref_contains_batch,
    ref_decide_batch,
    ref_decide_core,
    ref_decide_one,
    ref_decide_windows_batch,
    ref_margin,
    ref_validate,
    ref_windows,
    ref_windows_batch,
)
from hmhs.tolerances import REL_TOL

FAMILIES = ("constant", "switch-once")
KERNELS = ("fast", "reference")


# ----------------------------------------------------------------------------------------------
# API
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Zone:
    """One conflict zone for the kernels: ``agent`` index, ego interval, agent interval (m)."""

    agent: int
    ego: tuple[float, float]
    other: tuple[float, float]


@dataclass(frozen=True)
class PlanDecision(SupervisorDecision):
    """A supervisor decision with its safety margin.

    Attributes
    ----------
    u : float
        Input to hold for the next step.
    overridden : bool
        ``u_desired`` was not admissible.
    margin : float
        Seconds of slack of the best known plan "``u``, then a plan of the family" over every
        active zone (``inf``: no active zone; negative: no feasible plan, the state is in the
        capture set).
    """

    u: float
    overridden: bool
    margin: float


class PlanSupervisor:
    """Sampled-time supervisor for one ego vehicle and N agents (module docstring).

    Parameters
    ----------
    ego : LongitudinalDynamics
        The controlled vehicle.
    u_bounds : (float, float)
        Its input range ``[u_L, u_H]``.
    agents : sequence of LongitudinalDynamics
        The N uncontrolled vehicles (their input is their acceleration).
    zones : sequence of Zone
        Conflict zones (several per agent allowed).
    accel_bounds : sequence (one per agent) of mapping frozenset[str] -> (a_low, a_high)
        Acceleration bounds per estimate of each agent; pass those of ``Reach(q̂)`` (Lemma 1).
    dt : float
        Sampling period, ``> 0``.
    family : {"constant", "switch-once"}
        Plan family ``F``.
    horizon : float
        Horizon (s) of the switch-once family: ``S = ceil(horizon / dt)`` switch steps.
    u_resolution : float, optional
        Bisection resolution of the override (relative to ``u_H − u_L``); default ``REL_TOL``
        for ``"constant"`` (as :class:`~hmhs.supervisor.order.OrderSupervisor`), ``1e-4`` for
        ``"switch-once"`` (each bisection step there is a plan search).
    kernels : {"fast", "reference"}
        ``"fast"`` (default): each zone's constant-continuation predicates evaluated once, and
        the switch-once search runs its per-zone bisections lazily and stops as soon as their
        gaps rule out every plan; ``"reference"``: every bisection run to the end. Both make
        the same closed-form evaluations wherever the result depends on them, so they give the
        same decisions and sets bit for bit; the reference is kept for that check and for
        benchmarks.
    """

    def __init__(
        self,
        ego: LongitudinalDynamics,
        u_bounds: tuple[float, float],
        agents: Sequence[LongitudinalDynamics],
        zones: Sequence[Zone],
        accel_bounds: Sequence[Mapping[frozenset[str], tuple[float, float]]],
        dt: float,
        family: str = "constant",
        horizon: float = 60.0,
        u_resolution: float | None = None,
        *,
        kernels: str = "fast",
    ) -> None:
        if kernels not in KERNELS:
            raise field_error(ModelError, "kernels", f"must be one of {list(KERNELS)}", kernels)
        if not isinstance(ego, LongitudinalDynamics):
            raise field_error(ModelError, "ego", "must be a LongitudinalDynamics", type(ego).__name__)
        ul, uh = check_interval(ModelError, "u_bounds", u_bounds)
        agents = tuple(agents)
        if not agents:
            raise field_error(ModelError, "agents", "must hold at least one agent")
        for i, a in enumerate(agents):
            if not isinstance(a, LongitudinalDynamics):
                raise field_error(ModelError, f"agents[{i}]", "must be a LongitudinalDynamics",
                                  type(a).__name__)
        zones = tuple(zones)
        if not zones:
            raise field_error(ModelError, "zones", "must hold at least one conflict zone")
        for k, z in enumerate(zones):
            if not isinstance(z, Zone) or not 0 <= z.agent < len(agents):
                raise field_error(ModelError, f"zones[{k}]",
                                  f"must be a Zone with agent in [0, {len(agents) - 1}]", z)
        dt = check_finite(ModelError, "dt", dt)
        if dt <= 0:
            raise field_error(ModelError, "dt", "must be > 0", dt)
        if family not in FAMILIES:
            raise field_error(ModelError, "family", f"must be one of {list(FAMILIES)}", family)
        horizon = check_finite(ModelError, "horizon", horizon)
        if horizon < 0:
            raise field_error(ModelError, "horizon", "must be >= 0", horizon)
        if len(accel_bounds) != len(agents):
            raise field_error(ModelError, "accel_bounds", f"must hold {len(agents)} mappings",
                              len(accel_bounds))
        estimates: list[tuple[frozenset[str], ...]] = []
        rows: list[list[tuple[float, float]]] = []
        for i, mapping in enumerate(accel_bounds):
            if not isinstance(mapping, Mapping) or not mapping:
                raise field_error(ModelError, f"accel_bounds[{i}]",
                                  "must be a non-empty mapping estimate -> (lo, hi)", mapping)
            keys: list[frozenset[str]] = []
            vals: list[tuple[float, float]] = []
            for key, value in mapping.items():
                if isinstance(key, str) or not isinstance(key, Iterable):
                    raise field_error(ModelError, f"accel_bounds[{i}]",
                                      "keys must be sets of modes", key)
                keys.append(frozenset(key))
                vals.append(check_accel_bounds(value, f"accel_bounds[{i}][{sorted(key)}]"))
            estimates.append(tuple(keys))
            rows.append(vals)
        m = max(len(r) for r in rows)
        acc = np.zeros((len(agents), m, 2))
        for i, r in enumerate(rows):
            acc[i, : len(r)] = r
        self.ego = ego
        self.u_bounds = (ul, uh)
        self.agents = agents
        self.zones = zones
        self.dt = dt
        self.family = family
        self.horizon = horizon
        self.horizon_steps = int(math.ceil(horizon / dt - REL_TOL * horizon / dt)) if horizon else 0
        self.estimates: tuple[tuple[frozenset[str], ...], ...] = tuple(estimates)
        self._index = [{q: j for j, q in enumerate(keys)} for keys in estimates]
        self._kind = FAMILIES.index(family)
        if u_resolution is None:
            u_resolution = REL_TOL if family == "constant" else 1e-4
        self._res = float(u_resolution) * (uh - ul)
        self._e = np.array([*ego.params, ul, uh])
        self._agents = np.array([a.params for a in agents], dtype=np.float64).reshape(-1, 5)
        self._tol = kernel_tolerances(ego, *agents)
        self._za = np.array([z.agent for z in zones], dtype=np.int64)
        self._zones = np.array([[*z.ego, *z.other] for z in zones], dtype=np.float64)
        self._acc = acc
        self._acc_n = np.array([len(r) for r in rows], dtype=np.int64)
        nz = len(zones)
        self._scratch = (np.empty(nz), np.empty(nz), np.empty(nz, dtype=np.bool_),
                         np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64),
                         np.empty(nz, dtype=np.int64))
        self._sets: dict[tuple[int, ...], PlanCaptureSet] = {}
        self.kernels = kernels
        self._fast = kernels == "fast"
        self._work = fast_work(nz)
        # N = 1, one zone, constant family, no stopping vehicle: this is Prop. 15 exactly, and
        # the two-agent kernels (one fused pass, two array arguments) are the fastest form of it
        # (tests check the generic kernels against them: identical decisions and sets)
        self._prop15 = None
        if (family == "constant" and len(agents) == 1 and nz == 1 and ego.vmin > 0
                and agents[0].vmin > 0 and u_resolution == REL_TOL):
            from hmhs.pre.order import TwoAgentGame
            from hmhs.supervisor.order import OrderSupervisor

            z = zones[0]
            game = TwoAgentGame(ego, ul, uh, z.ego, agents[0], z.other)
            self._prop15 = OrderSupervisor(game, dict(zip(estimates[0], rows[0], strict=True)),
                                           dt)

    # --- helpers ---------------------------------------------------------------------------

    @property
    def state_dim(self) -> int:
        """``2 N + 2``: ``(p0, v0, p1, v1, ..., pN, vN)``."""
        return 2 * len(self.agents) + 2

    def kernel_arrays(self) -> dict[str, Any]:
        """The packed arguments of :func:`windows_kernel`, :func:`decide_kernel` and
        :func:`margin_kernel` (for a caller that fuses the decision into its own numba kernel,
        e.g. ``hmhs.integrations.sumo``): ``e`` (ego parameters and input bounds), ``agents``,
        ``tol``, ``zone_agent``, ``zones``, ``acc`` (bounds per agent and estimate row),
        ``kind`` (family code), ``horizon_steps`` and ``resolution`` (of the bisection)."""
        return {"e": self._e, "agents": self._agents, "tol": self._tol, "zone_agent": self._za,
                "zones": self._zones, "acc": self._acc, "kind": self._kind,
                "horizon_steps": self.horizon_steps, "resolution": self._res}

    def estimate_index(self, estimate: Sequence[Iterable[str]]) -> np.ndarray:
        """Per-agent row indices (into :attr:`estimates`) of a joint estimate."""
        if isinstance(estimate, (str, frozenset, set)) or len(estimate) != len(self.agents):
            raise field_error(EstimatorError, "estimate",
                              f"must be a tuple of {len(self.agents)} per-agent mode sets",
                              estimate)
        out = np.empty(len(self.agents), dtype=np.int64)
        for i, q in enumerate(estimate):
            key = q if isinstance(q, frozenset) else frozenset(q)
            try:
                out[i] = self._index[i][key]
            except KeyError:
                raise field_error(EstimatorError, f"estimate[{i}]",
                                  "is not one of the agent's estimates", sorted(key)) from None
        return out

    def accel_rows(self, estimate_index: Any) -> np.ndarray:
        """Acceleration bounds ``(..., N, 2)`` of per-agent estimate rows ``(..., N)`` (the
        Lemma 1 bands the supervisor uses; public for the robust decisions of
        :mod:`hmhs.supervisor.robust`)."""
        idx = np.asarray(estimate_index, dtype=np.int64)
        if idx.shape[-1:] != (len(self.agents),):
            raise field_error(StateError, "estimate_index",
                              f"must have shape (..., {len(self.agents)})", idx.shape)
        return self._acc[np.arange(len(self.agents)), idx]

    @property
    def prop15(self) -> Any:
        """The two-agent ``OrderSupervisor`` this supervisor decides with when it is Prop. 15
        exactly (N = 1, one zone, constant family, moving vehicles), else None."""
        return self._prop15

    def _state(self, state: Any, field: str = "state") -> np.ndarray:
        x = np.array(state, dtype=np.float64).reshape(-1)
        if x.shape != (self.state_dim,):
            raise field_error(StateError, field, f"must have {self.state_dim} entries "
                              "(p0, v0, p1, v1, ...)", np.shape(state))
        return x

    def _raise(self, code: int, x: np.ndarray, ud: float, field: str = "state") -> None:
        if code >= 1000:
            i = code - 1000
            raise field_error(StateError, f"estimate_index[..., {i}]",
                              f"must be in [0, {len(self.estimates[i]) - 1}]")
        if code == 999:
            raise field_error(StateError, "u_desired", f"must be finite and in [u_low, u_high] = "
                              f"[{self.u_bounds[0]}, {self.u_bounds[1]}]", float(ud))
        col = code - 1
        if col % 2 == 0:
            raise field_error(StateError, f"{field}[{col}]", "must be finite", float(x[col]))
        i = (col - 1) // 2
        dyn = self.ego if i == 0 else self.agents[i - 1]
        raise speed_error(f"{field}[{col}]", dyn, float(x[col]))

    # --- windows and decisions -------------------------------------------------------------

    def windows(self, estimate: Sequence[Iterable[str]], state: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-zone agent windows ``(t_in, t_out)`` (Lemma 1 bands) at ``state``."""
        x = self._state(state)
        code = ref_validate(self._e, self._agents, self._tol, x)
        if code:
            self._raise(code, self._state(state), 0.0)
        t_in, t_out = np.empty(len(self.zones)), np.empty(len(self.zones))
        ref_windows(self._agents, self._za, self._zones, self._acc, self.estimate_index(estimate), x,
                 t_in, t_out)
        return t_in, t_out

    def windows_batch(self, estimate_index: Any, states: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`windows` for ``(n, N)`` estimate rows and ``(n, 2N+2)`` states (unvalidated
        speeds are not clipped: pass states the closed loop produced)."""
        x = np.ascontiguousarray(states, dtype=np.float64)
        idx = np.ascontiguousarray(estimate_index, dtype=np.int64)
        n = x.shape[0]
        t_in, t_out = np.empty((n, len(self.zones))), np.empty((n, len(self.zones)))
        ref_windows_batch(self._agents, self._za, self._zones, self._acc, idx, x, t_in, t_out)
        return t_in, t_out

    def decide(self, estimate: Sequence[Iterable[str]], state: Any, u_desired: float
               ) -> SupervisorDecision:
        """The input to hold for the next ``dt`` (module docstring)."""
        if self._prop15 is not None and type(estimate) is tuple and len(estimate) == 1:
            return self._prop15.decide(estimate[0], state, u_desired)  # Prop. 15 fast path
        est = self.estimate_index(estimate)
        x = self._state(state)
        x0 = x.copy()
        ud = float(u_desired)
        if self._fast:
            u, o, code = fast_decide_one(self._e, self._agents, self._tol, self._za, self._zones,
                                      self._acc, est, x, ud, self.dt, self._kind,
                                      self.horizon_steps, self._res, *self._scratch, *self._work)
        else:
            u, o, code = ref_decide_one(self._e, self._agents, self._tol, self._za, self._zones,
                                     self._acc, est, x, ud, self.dt, self._kind,
                                     self.horizon_steps, self._res, *self._scratch)
        if code:
            self._raise(code, x0, ud)
        return SupervisorDecision(float(u), bool(o))

    def decide_windows(self, t_in: Any, t_out: Any, ego_before: tuple[float, float],
                       ego_after: tuple[float, float], u_desired: float, *,
                       margin: bool = True) -> PlanDecision:
        """Decision from caller-computed windows and separate ego states (robust use);
        ``margin=False`` skips the margin search (``margin`` is then NaN).

        Parameters
        ----------
        t_in, t_out : (Z,) float
            Each zone's agent window (earliest entry, latest exit, s from now).
        ego_before : (p, v)
            Ego state for the BEFORE constraints (robust: the lowest, slowest corner).
        ego_after : (p, v)
            Ego state for the AFTER constraints (robust: the highest, fastest corner).
        u_desired : float
        """
        ti = np.ascontiguousarray(t_in, dtype=np.float64).reshape(-1)
        to = np.ascontiguousarray(t_out, dtype=np.float64).reshape(-1)
        nz = len(self.zones)
        if ti.shape != (nz,) or to.shape != (nz,) or np.any(np.isnan(ti)) or np.any(np.isnan(to)):
            raise field_error(StateError, "t_in, t_out", f"must be {nz} non-NaN times each")
        pb, vb = self._ego_state(ego_before, "ego_before")
        pa, va = self._ego_state(ego_after, "ego_after")
        ud = float(u_desired)
        ul, uh = self.u_bounds
        if not ul <= ud <= uh:
            self._raise(999, np.zeros(1), ud)
        t1, t2, act, lo, hi, fl = self._scratch
        if self._fast:
            u, o = fast_decide_core(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, ud,
                                 self.dt, self._kind, self.horizon_steps, self._res, act, lo, hi,
                                 fl, *self._work)
            mg = fast_margin(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, u, self.dt,
                          self._kind, self.horizon_steps, act, lo, hi, fl,
                          *self._work) if margin else math.nan
        else:
            u, o = ref_decide_core(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, ud,
                                self.dt, self._kind, self.horizon_steps, self._res, act, lo, hi,
                                fl)
            mg = ref_margin(self._e, self._tol, self._zones, ti, to, pb, vb, pa, va, u, self.dt,
                         self._kind, self.horizon_steps, act, lo, hi, fl) if margin else math.nan
        return PlanDecision(float(u), bool(o), float(mg))

    def decide_windows_batch(self, t_in: Any, t_out: Any, ego_before: Any, ego_after: Any,
                             u_desired: Any, *, margin: bool = False
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Vectorised :meth:`decide_windows`: ``(u, overridden, margin or None)``, shape ``(n,)``.

        Parameters
        ----------
        t_in, t_out : (n, Z) float
        ego_before, ego_after : (n, 2) float
            ``(p, v)`` per state (speeds within the ego's bounds, clipped within the slack).
        u_desired : (n,) float
        margin : bool
            Also return the margin of each applied input (costs one more plan search).
        """
        nz = len(self.zones)
        ti = np.ascontiguousarray(t_in, dtype=np.float64)
        to = np.ascontiguousarray(t_out, dtype=np.float64)
        ud = np.ascontiguousarray(u_desired, dtype=np.float64).reshape(-1)
        n = ud.shape[0]
        if ti.shape != (n, nz) or to.shape != (n, nz) or np.isnan(ti).any() or np.isnan(to).any():
            raise field_error(StateError, "t_in, t_out", f"must be non-NaN arrays of shape ({n}, {nz})",
                              (ti.shape, to.shape))
        ul, uh = self.u_bounds
        bad = ~((ud >= ul) & (ud <= uh))
        if bad.any():
            self._raise(999, np.zeros(1), float(ud[bad][0]))
        ego = []
        for name, arr in (("ego_before", ego_before), ("ego_after", ego_after)):
            a = np.array(arr, dtype=np.float64)
            if a.shape != (n, 2) or not np.isfinite(a).all():
                raise field_error(StateError, name, f"must be finite, shape ({n}, 2)", a.shape)
            slack = self._tol[2]
            if ((a[:, 1] < self.ego.vmin - slack) | (a[:, 1] > self.ego.vmax + slack)).any():
                k = int(np.flatnonzero((a[:, 1] < self.ego.vmin - slack)
                                       | (a[:, 1] > self.ego.vmax + slack))[0])
                raise speed_error(f"{name}[{k}, 1]", self.ego, float(a[k, 1]))
            a[:, 1] = np.clip(a[:, 1], self.ego.vmin, self.ego.vmax)
            ego.append(a)
        out_u = np.empty(n)
        out_o = np.empty(n, dtype=np.bool_)
        out_m = np.empty(n)
        kern = fast_decide_windows_batch if self._fast else ref_decide_windows_batch
        kern(self._e, self._tol, self._zones, ti, to, ego[0], ego[1], ud, self.dt, self._kind,
             self.horizon_steps, self._res, out_u, out_o, out_m, bool(margin))
        return out_u, out_o, (out_m if margin else None)

    def _ego_state(self, value: Any, field: str) -> tuple[float, float]:
        try:
            p, v = (float(s) for s in value)
        except (TypeError, ValueError):
            raise field_error(StateError, field, "must be (p, v)", value) from None
        if not math.isfinite(p):
            raise field_error(StateError, f"{field}[0]", "must be finite", p)
        vc = clip_speed(v, self.ego.vmin, self.ego.vmax, self._tol[2])
        if math.isnan(vc):
            raise speed_error(f"{field}[1]", self.ego, v)
        return p, vc

    def decide_full(self, estimate: Sequence[Iterable[str]], state: Any, u_desired: float
                    ) -> PlanDecision:
        """:meth:`decide` plus the safety margin of the applied input (seconds)."""
        x = self._state(state)
        t_in, t_out = self.windows(estimate, x)
        return self.decide_windows(t_in, t_out, (x[0], x[1]), (x[0], x[1]), u_desired)

    def decide_batch(self, estimate_index: Any, states: Any, u_desired: Any
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`decide`: ``(u, overridden)`` arrays of shape ``(n,)``.

        Parameters
        ----------
        estimate_index : int array (n, N)
            Per state and agent, the row into :attr:`estimates` ``[agent]``.
        states : float array (n, 2N+2)
        u_desired : float array (n,)
        """
        x = np.ascontiguousarray(states, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.state_dim:
            raise field_error(StateError, "states", f"must have shape (n, {self.state_dim})",
                              x.shape)
        n = x.shape[0]
        idx = np.asarray(estimate_index)
        if idx.ndim == 1 and len(self.agents) == 1:
            idx = idx[:, None]
        if idx.shape != (n, len(self.agents)) or not np.issubdtype(idx.dtype, np.integer):
            raise field_error(StateError, "estimate_index",
                              f"must be an integer array of shape ({n}, {len(self.agents)})",
                              (idx.shape, str(idx.dtype)))
        ud = np.ascontiguousarray(u_desired, dtype=np.float64)
        if ud.shape != (n,):
            raise field_error(StateError, "u_desired", f"must have shape ({n},)", ud.shape)
        if self._prop15 is not None:
            return self._prop15.decide_batch(idx[:, 0], x, ud)
        out_u = np.empty(n)
        out_o = np.empty(n, dtype=np.bool_)
        codes = np.empty(n, dtype=np.int64)
        kern = fast_decide_batch if self._fast else ref_decide_batch
        kern(self._e, self._agents, self._tol, self._za, self._zones, self._acc, self._acc_n,
             np.ascontiguousarray(idx, dtype=np.int64), x, ud, self.dt, self._kind,
             self.horizon_steps, self._res, out_u, out_o, codes)
        bad = np.flatnonzero(codes)
        if bad.size:
            i = int(bad[0])
            self._raise(int(codes[i]), x[i], float(ud[i]), field=f"states[{i}]")
        return out_u, out_o

    def capture_set(self, estimate: Sequence[Iterable[str]]) -> PlanCaptureSet:
        """The capture set of a joint estimate: states from which no plan of the family is
        feasible (Lemma 1 bands of each agent's ``Reach(q̂_i)``)."""
        key = tuple(int(i) for i in self.estimate_index(estimate))
        if key not in self._sets:
            self._sets[key] = PlanCaptureSet(self, np.array(key, dtype=np.int64))
        return self._sets[key]


#: Public names of the kernels behind :meth:`PlanSupervisor.windows` (``windows_kernel(agents,
#: zone_agent, zones, acc, est_rows, x, t_in, t_out)``) and :meth:`PlanSupervisor.decide_windows`
#: (``decide_kernel(e, tol, zones, t_in, t_out, pb, vb, pa, va, u_desired, dt, kind, S, res, act,
#: lo, hi, fl) -> (u, overridden)``, ``margin_kernel(..., u, dt, kind, S, act, lo, hi, fl)``);
#: arguments from :meth:`PlanSupervisor.kernel_arrays`, scratch arrays of length Z. Unvalidated:
#: the caller passes finite states with speeds in range and ``u_desired`` in the input bounds,
#: as ``validate_kernel(e, agents, tol, x)`` checks them (speeds clipped in place within the
#: kernels' slack; 0, or ``1 + column`` of the first bad entry).
validate_kernel = ref_validate
windows_kernel = ref_windows
decide_kernel = ref_decide_core
margin_kernel = ref_margin


class PlanCaptureSet(Set):
    """Capture set of one joint estimate for :class:`PlanSupervisor` (closed; see module doc).

    For one zone and the ``"constant"`` family it is ``Pre_L ∩ Pre_H`` of Prop. 15, evaluated
    with the same comparisons as :class:`hmhs.pre.order.OrderCaptureSet`.
    """

    def __init__(self, supervisor: PlanSupervisor, est: np.ndarray) -> None:
        self._sup = supervisor
        self._est = est

    @property
    def dim(self) -> int:
        return self._sup.state_dim

    def contains(self, points: Any) -> np.ndarray:
        """Membership of states ``(..., 2N+2)``; bool array of shape ``(...)``."""
        s = self._sup
        arr = np.asarray(points, dtype=np.float64)
        if arr.ndim == 0 or arr.shape[-1] != s.state_dim:
            raise field_error(StateError, "states", f"must have shape (..., {s.state_dim})",
                              arr.shape)
        if s._prop15 is not None:
            return s._prop15.capture_set(s.estimates[0][self._est[0]]).contains(arr)
        shape = arr.shape[:-1]
        flat = np.ascontiguousarray(arr.reshape(-1, s.state_dim))
        out = np.empty(flat.shape[0], dtype=np.bool_)
        codes = np.empty(flat.shape[0], dtype=np.int64)
        kern = fast_contains_batch if s._fast else ref_contains_batch
        kern(s._e, s._agents, s._tol, s._za, s._zones, s._acc, self._est, flat, s._kind,
             s.horizon_steps, s.dt, out, codes)
        bad = np.flatnonzero(codes)
        if bad.size:
            i = int(bad[0])
            s._raise(int(codes[i]), flat[i], 0.0, field=f"states[{i}]")
        return out.reshape(shape)

    def is_empty(self) -> bool:
        """Never empty: it contains the conflict zones at every admissible speed."""
        return False

    def __repr__(self) -> str:
        est = [sorted(self._sup.estimates[i][j]) for i, j in enumerate(self._est)]
        return f"PlanCaptureSet(family={self._sup.family!r}, estimate={est})"
