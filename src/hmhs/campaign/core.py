"""Supervisor variants and the per-episode measurements of a campaign.

Five ways of running the intersection closed loop (``hmhs.simulate``) on the same episodes:

- ``none``: the driver alone (u = u_d);
- ``unaware``: the supervisor of eq. (3)-(4) with the estimate fixed at Q = {a,b,c} (Ĉ_Q);
- ``estimator``: the paper's estimator (Sec. VIII, moving-average events);
- ``set-membership``: the same estimator driven by the exact information-state update of Def. 7
  (``hmhs.set_membership.SetMembershipRule``);
- ``oracle``: the true mode q is known; the supervisor uses Ĉ_{Reach(q)} (the mode can still switch
  later, so Reach(q), not {q}, is what the supervisor must guard against, Lemma 1).

A :class:`Probe` sits between ``simulate`` and the supervisor. ``simulate`` asks for the
disturbance of a step (``(t, x, mode)``: the probe learns the true mode of the step) before it asks
the supervisor for the input, so the probe sees at each step the true mode, the estimate the
supervisor uses, the state, u_d and the applied u. From these it measures, per episode: steps
where the true mode is outside the estimate (Def. 10 (i)), the summed estimate size, the first
time the estimate is a singleton, Σ|u − u_d|, and the first sample at which vehicle 1 has left
its conflict interval. Collisions (exact, between samples), minimum separation, override counts
and mode switch times come from ``hmhs.simulate.SimulationResult``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from hmhs.detection import SilentRule
from hmhs.errors import ConfigError, EstimatorError, field_error

SUPERVISORS: tuple[str, ...] = ("none", "unaware", "estimator", "set-membership", "oracle")
ESTIMATING: tuple[str, ...] = ("estimator", "set-membership", "oracle")


def check_supervisors(names: Any) -> tuple[str, ...]:
    """Validate a supervisor selection: ``"all"``, one name or a sequence of names."""
    if isinstance(names, str):
        names = SUPERVISORS if names == "all" else (names,)
    out = tuple(names)
    if not out:
        raise field_error(ConfigError, "supervisor", f"must name at least one of {list(SUPERVISORS)}")
    for name in out:
        if name not in SUPERVISORS:
            raise field_error(ConfigError, "supervisor", f"must be 'all' or one of {list(SUPERVISORS)}", name)
    if len(set(out)) != len(out):
        raise field_error(ConfigError, "supervisor", "names must be unique", list(out))
    return tuple(s for s in SUPERVISORS if s in out)


@dataclasses.dataclass(frozen=True)
class ModelContext:
    """Everything built once per process for a parameter set (capture sets, supervisor, tables)."""

    params: Any
    loop: Any  # TwoVehicleLoop, supervised
    supervisor: Any  # OrderSupervisor
    capture_initial: Any  # Ĉ of Reach(q̄o)
    member: np.ndarray  # (M, K) bool: chain mode k in supervisor estimate j
    sizes: np.ndarray  # (M,) estimate sizes
    oracle_index: np.ndarray  # (K,) supervisor index of Reach(mode k)
    initial_index: int  # supervisor index of the initial estimate


@functools.lru_cache(maxsize=8)
def model_context(params: Any) -> ModelContext:
    """Build (and cache per process) the closed loop and lookup tables for ``params``."""
    from hmhs.examples import intersection as ix

    loop = ix.closed_loop(params, supervised=True)
    sup = loop.supervisor
    sys_ = ix.system(params)
    est = loop.estimator
    member = np.array([[q in e for q in ix.MODES] for e in sup.estimates], dtype=bool)
    sizes = np.array([len(e) for e in sup.estimates], dtype=np.int64)
    index = {e: j for j, e in enumerate(sup.estimates)}
    oracle = np.array([index[sys_.reach({q})] for q in ix.MODES], dtype=np.int64)
    return ModelContext(
        params=params,
        loop=loop,
        supervisor=sup,
        capture_initial=sup.capture_set(est.initial),
        member=member,
        sizes=sizes,
        oracle_index=oracle,
        initial_index=index[est.initial],
    )


class Probe:
    """Supervisor wrapper that measures each step (see the module docstring).

    Parameters
    ----------
    ctx : ModelContext
    inner : OrderSupervisor or None
        The supervisor deciding the input (None: the driver alone).
    batch : int
    disturbance : (N, S) array
        Vehicle 2's disturbance per episode and step (already scaled).
    oracle : bool
        Replace the estimate by Reach(true mode of the step).
    """

    def __init__(self, ctx: ModelContext, inner: Any, batch: int, disturbance: np.ndarray,
                 oracle: bool = False) -> None:
        self.ctx = ctx
        self.inner = inner
        self.estimates = ctx.supervisor.estimates
        self.oracle = oracle
        self.dt = float(ctx.params.dt)
        self.hi1 = float(ctx.params.U1)
        self._d = np.ascontiguousarray(np.asarray(disturbance, dtype=float).T)  # (S, N) rows per step
        self._mode = np.zeros(batch, dtype=np.int64)
        self._k_mode = -1
        self._k = 0
        self.violations = np.zeros(batch, dtype=np.int64)
        self.size_sum = np.zeros(batch, dtype=np.int64)
        self.singleton_time = np.full(batch, np.nan)
        self.clear_time = np.full(batch, np.nan)
        self.abs_du = np.zeros(batch)

    def disturbance(self, t: float, x: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``Scenario.disturbance`` callable; records the true mode of the step."""
        k = round(t / self.dt)
        self._k_mode = k
        self._mode = np.asarray(mode, dtype=np.int64).copy()
        return self._d[k]

    def decide_batch(self, estimate_index: np.ndarray, states: np.ndarray, u_desired: np.ndarray):
        """Measure, then delegate to the inner supervisor (same contract as ``OrderSupervisor``)."""
        k = self._k
        if self._k_mode != k:
            raise RuntimeError(
                "campaign probe: simulate must ask for the disturbance of a step before the input"
            )
        idx = np.asarray(estimate_index, dtype=np.int64)
        if self.oracle:
            idx = self.ctx.oracle_index[self._mode]
        self.violations += ~self.ctx.member[idx, self._mode]
        size = self.ctx.sizes[idx]
        self.size_sum += size
        t = k * self.dt
        self.singleton_time[(size == 1) & np.isnan(self.singleton_time)] = t
        self.clear_time[(states[:, 0] > self.hi1) & np.isnan(self.clear_time)] = t
        if self.inner is None:
            u = np.array(u_desired, dtype=float)
            ov = np.zeros(u.shape[0], dtype=bool)
        else:
            u, ov = self.inner.decide_batch(idx, states, u_desired)
        self.abs_du += np.abs(u - u_desired)
        self._k = k + 1
        return u, ov


def _rule_factory(name: str, params: Any, est: Any, holder: list,
                  speed_error: float = 0.0) -> Callable[[], Any]:
    from hmhs.examples.intersection import MovingAverageRule, set_membership_rule

    def make() -> Any:
        if name == "estimator":
            rule = MovingAverageRule(params, est, speed_error=speed_error)
        elif name == "set-membership":
            rule = set_membership_rule(params, est, speed_error=speed_error)
        else:
            rule = SilentRule()
        holder.append(rule)
        return rule

    return make


def run_variant(
    name: str,
    ctx: ModelContext,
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
        One of :data:`SUPERVISORS`.
    ctx : ModelContext
    initial_state : (N, 4)
    switch_times : (N, 2) or callable (``hmhs.simulate.Scenario.switch_times``)
    disturbance : (N, S)
        Vehicle 2's disturbance per step (the real one: may exceed the model's d̄ when
        ``disturbance_bound`` is larger).
    desired : float or callable
        Driver 1's desired input (``Scenario.desired_input``).
    duration : float
        Simulated time; S = round(duration / dt).
    disturbance_bound : float, optional
        Real bound of |d| (default: the model's d̄). The supervisor and the estimators always
        assume the model's d̄.
    seed : int
        Recorded in the simulation result.
    measurement : hmhs.measurement.ErrorSetting, optional
        Noisy, delayed sensing (``hmhs.supervisor.robust.MeasuredController``; docs/noise.md).

    Returns
    -------
    dict of (N,) arrays
        collision, min_separation, overrides, abs_du, clear_time, violations, size_sum,
        singleton_time, b_time (time the true mode became b), inconsistent (set-membership only).
    """
    from hmhs.simulate import Scenario, simulate

    if name not in SUPERVISORS:
        raise field_error(ConfigError, "supervisor", f"must be one of {list(SUPERVISORS)}", name)
    loop = ctx.loop
    n = initial_state.shape[0]
    holder: list = []
    inner = None if name == "none" else ctx.supervisor
    rules = _rule_factory(name, ctx.params, loop.estimator, holder)
    ctl = None
    if measurement is not None and inner is not None:
        from hmhs.examples.intersection import agents
        from hmhs.supervisor.robust import measured_controller

        p = ctx.params
        # error sequences differ per chunk: their seed combines the setting's and the chunk's
        mixed = np.random.SeedSequence([int(measurement.seed), int(seed)]).generate_state(1)[0]
        measurement = dataclasses.replace(measurement, seed=int(mixed))
        ev = float(measurement.model.errors(2)[1][1]) if measurement.robust else 0.0
        ctl = measured_controller(
            ctx.supervisor, agents(p), measurement,
            bands=[(b - p.d_bar, b + p.d_bar) for b in p.beta.values()],
            window_steps=p.window_steps, per_step_rule=(name == "set-membership"),
        )
        inner = ctl
        rules = ctl.rule_factory(_rule_factory(name, p, loop.estimator, holder, speed_error=ev))
    probe = Probe(ctx, inner, n, disturbance, oracle=(name == "oracle"))
    changes: dict[str, Any] = {
        "rule_factory": rules,
        "supervisor": probe,
    }
    if disturbance_bound is not None:
        changes["d_bar"] = float(disturbance_bound)
    variant = dataclasses.replace(loop, **changes)
    scenario = Scenario(
        initial_state=initial_state, switch_times=switch_times, duration=duration,
        desired_input=desired, disturbance=probe.disturbance, seed=int(seed),
    )
    res = simulate(variant, scenario, record=False)
    clear = probe.clear_time.copy()
    late = np.isnan(clear) & (res.final_state[:, 0] > ctx.params.U1)
    clear[late] = res.steps * res.dt
    rule = holder[0] if holder else None
    inconsistent = getattr(rule, "inconsistent", np.zeros(n, dtype=bool))
    return {
        "collision": res.collision.copy(),
        "min_separation": res.min_separation.copy(),
        "overrides": res.overrides.copy(),
        "abs_du": probe.abs_du,
        "clear_time": clear,
        "violations": probe.violations,
        "size_sum": probe.size_sum,
        "singleton_time": probe.singleton_time,
        "b_time": res.mode_switch_times[:, 1].copy(),
        "inconsistent": np.asarray(inconsistent, dtype=bool).copy(),
        # measurement errors: no admissible input for the first box (outside the safety claim)
        "initial_infeasible": np.zeros(n, dtype=bool) if ctl is None else ctl.initial_infeasible.copy(),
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
