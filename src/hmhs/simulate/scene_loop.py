"""The closed loop of a scene of any number of agents: :class:`SceneScenario` and
:func:`simulate_scene` (the one closed loop; see ``hmhs.simulate``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs.errors import ConfigError, StateError, field_error
from hmhs.simulate.common import (
    InputPolicy,
    as_batch,
    check_range,
    zone_hits,
)
from hmhs.simulate.results import SceneResult


@dataclass(frozen=True)
class SceneScenario:
    """What happens in a run of a scene: initial states, hidden drivers, the controlled driver.

    Parameters
    ----------
    initial_state : array-like (2N+2,) or (n, 2N+2)
        ``(p0, v0, p1, v1, ...)`` at t = 0; speeds within each vehicle's bounds.
    switch_times : None, sequence or callable
        None: no mode switches. A sequence with one entry per agent: the times of its switches
        along its declared mode order (each consecutive pair must be one transition of the
        agent), shape (K_i − 1,) or (n, K_i − 1), ``inf`` = never, nondecreasing; a switch takes
        effect at the first sample ``t_k >= t``. A callable ``(t, states (n, 2N+2), modes (n, N))
        -> modes (n, N)`` returns the new mode indices at ``t_k`` (feedback-timed, adversarial);
        each must be reachable from the current mode (Def. 5).
    initial_modes : array-like (N,) or (n, N) of int, optional
        Mode indices at t = 0 (default: each agent's first mode); must lie in ``q̄o``.
    duration : float
        Simulated time; ``round(duration / dt)`` steps.
    desired_input : float or callable
        The controlled vehicle's driver: a constant or ``(t, states) -> (n,)``.
    disturbance : "uniform", "bang-bang", float or callable
        Per step, episode and agent: uniform on ``[−d̄_i, d̄_i]``, ``±d̄_i`` with probability 1/2,
        a constant, or ``(t, states, modes) -> (n, N)``; held over the step.
    seed : int
        Seed of the generator of the random disturbances.
    episodes : int, optional
        Number of episodes when the inputs are single.
    disturbance_bound : float or sequence of float, optional
        The real bound of ``|d|`` per agent (default: each agent's model ``d̄``). Larger than
        ``d̄`` is the negative control "agents outside the model": the plant draws and accepts
        disturbances up to it while the supervisor and the estimators assume ``d̄``.
    """

    initial_state: Any
    switch_times: Any = None
    initial_modes: Any = None
    duration: float = 60.0
    desired_input: InputPolicy = 0.0
    disturbance: Any = "uniform"
    seed: int = 0
    episodes: int | None = None
    disturbance_bound: Any = None


def _sensing_record(loop: Any, ctl: Any) -> dict[str, Any]:
    """What the measured loop records (``SceneResult.sensing``)."""
    na = ctl.n_agents
    n = ctl.batch
    mons = ctl.monitors
    count = np.stack([m.count for m in mons], axis=1) if mons else np.zeros((n, na), dtype=np.int64)
    first = np.stack([m.first_time for m in mons], axis=1) if mons else np.full((n, na), np.nan)
    return {
        "model": ctl.model.to_dict(), "error_policy": loop.error_policy,
        "error_seed": int(loop.error_seed), "robust": bool(loop.robust),
        "envelopes": [None if e is None else list(e) for e in ctl.envelopes],
        "initial_infeasible": ctl.initial_infeasible.copy(), "infeasible": ctl.infeasible.copy(),
        "flagged": ctl.flagged(), "inconsistent": ctl.inconsistent.copy(),
        "ego_inconsistent": ctl.ego_inconsistent.copy(),
        "violation_count": count, "first_violation_time": first, "violations": ctl.violations(),
    }


def _chain_switches(agent: Any, value: Any, n: int, i: int) -> np.ndarray:
    """Switch times of agent ``i`` along its declared mode order: (n, K-1) array."""
    names = agent.mode_names
    k = len(names)
    step = {(s, t) for s, _, t in agent.transitions}
    for a, b in zip(names, names[1:], strict=False):
        if (a, b) not in step:
            raise field_error(ConfigError, f"switch_times[{i}]",
                              f"needs {agent.name}'s modes in a chain: no transition {a} -> {b}")
    sw = np.asarray(value, dtype=float)
    if sw.ndim == 1:
        sw = sw[None, :]
    if sw.ndim != 2 or sw.shape[1] != k - 1 or sw.shape[0] not in (1, n):
        raise field_error(ConfigError, f"switch_times[{i}]",
                          f"must have shape ({k - 1},) or ({n}, {k - 1})", sw.shape)
    if np.any(np.isnan(sw)) or np.any(sw < 0) or np.any(sw[:, 1:] < sw[:, :-1]):
        raise field_error(ConfigError, f"switch_times[{i}]", "must be >= 0 and nondecreasing",
                          sw.tolist())
    return np.array(np.broadcast_to(sw, (n, k - 1)), dtype=float)


def simulate_scene(loop: Any, scenario: SceneScenario, *, record: bool = True) -> SceneResult:
    """Run ``scenario`` on a scene's closed loop (n episodes in lockstep, N agents).

    One step [t_k, t_k+1] (as :func:`simulate`, for N agents): the loop's ``observe`` gives the
    measured states; every agent's detection rule updates its estimate (product estimator,
    docs/scene.md); the supervisor returns the applied input from the joint estimate and the
    measured state; each agent's hidden mode switches (scenario) and its disturbance is drawn and
    held; every vehicle advances exactly (``hmhs.kinematics.advance``); a collision in any zone
    is detected exactly between samples (closed-form occupancy windows of the step).

    Parameters
    ----------
    loop : SceneLoop or Scene
        A scene is run with its default loop (supervised, with estimation).
    scenario : SceneScenario
    record : bool
        Keep the per-step arrays.

    Returns
    -------
    SceneResult
    """
    from hmhs.estimator import OnlineEstimate
    from hmhs.kinematics import advance
    from hmhs.scene import Scene, SceneLoop

    if isinstance(loop, Scene):
        loop = loop.closed_loop()
    if not isinstance(loop, SceneLoop):
        raise field_error(ConfigError, "loop", "must be a SceneLoop or a Scene", type(loop).__name__)
    if not isinstance(scenario, SceneScenario):
        raise field_error(ConfigError, "scenario", "must be a SceneScenario",
                          type(scenario).__name__)
    scene = loop.scene
    agents = scene.agents
    na = len(agents)
    dim = scene.state_dim
    dt = float(scene.dt)
    if not (isinstance(scenario.duration, (int, float)) and math.isfinite(scenario.duration)):
        raise field_error(ConfigError, "duration", "must be a finite number", scenario.duration)
    steps = round(scenario.duration / dt)
    if steps < 1:
        raise field_error(ConfigError, "duration", f"must be >= dt = {dt}", scenario.duration)

    x0 = np.asarray(scenario.initial_state, dtype=float)
    if x0.ndim == 1:
        x0 = x0[None, :]
    if x0.ndim != 2 or x0.shape[1] != dim:
        raise field_error(StateError, "initial_state", f"must have shape ({dim},) or (n, {dim})",
                          x0.shape)
    sizes = {x0.shape[0]}
    sw_spec = scenario.switch_times
    switch_cb = sw_spec if callable(sw_spec) else None
    if sw_spec is not None and switch_cb is None:
        if isinstance(sw_spec, (str, bytes)) or len(sw_spec) != na:
            raise field_error(ConfigError, "switch_times", f"must hold one entry per agent ({na})")
        for s in sw_spec:
            a = np.asarray(s, dtype=float)
            if a.ndim == 2:
                sizes.add(a.shape[0])
    n = max(sizes) if scenario.episodes is None else int(scenario.episodes)
    if n < 1:
        raise field_error(ConfigError, "episodes", "must be >= 1", scenario.episodes)
    if not sizes <= {1, n}:
        raise field_error(ConfigError, "initial_state", "batch sizes of the inputs differ")
    x = np.array(np.broadcast_to(x0, (n, dim)), dtype=float)
    if not np.all(np.isfinite(x)):
        raise field_error(StateError, "initial_state", "must be finite")
    dyns = [scene.ego] + [a.dynamics for a in agents]
    for j, dyn in enumerate(dyns):
        check_range(x[:, 2 * j + 1], float(dyn.vmin), float(dyn.vmax),
                     f"initial_state[:, {2 * j + 1}] (speed)")

    # hidden modes
    n_modes = [len(a.modes) for a in agents]
    reach = []
    for a, sys_ in zip(agents, scene.systems, strict=True):
        names = a.mode_names
        reach.append(np.array([[t in sys_.reach({s}) for t in names] for s in names]))
    mode = np.zeros((n, na), dtype=np.int64)
    if scenario.initial_modes is not None:
        m0 = np.asarray(scenario.initial_modes)
        if m0.ndim == 1:
            m0 = m0[None, :]
        if m0.ndim != 2 or m0.shape[1] != na or m0.shape[0] not in (1, n) or not np.issubdtype(
            m0.dtype, np.integer
        ):
            raise field_error(ConfigError, "initial_modes",
                              f"must be integers of shape ({na},) or ({n}, {na})", m0.shape)
        mode[:] = m0
    for i, (a, sys_) in enumerate(zip(agents, scene.systems, strict=True)):
        if np.any(mode[:, i] < 0) or np.any(mode[:, i] >= n_modes[i]):
            raise field_error(ConfigError, f"initial_modes[:, {i}]",
                              f"must be in [0, {n_modes[i] - 1}]")
        allowed = np.array([q in sys_.initial_modes for q in a.mode_names])
        if not np.all(allowed[mode[:, i]]):
            raise field_error(ConfigError, f"initial_modes[:, {i}]",
                              f"must lie in {a.name}'s initial modes {sorted(sys_.initial_modes)}")
    k_sw: list[np.ndarray] | None = None
    if sw_spec is not None and switch_cb is None:
        k_sw = []
        for i, (a, s) in enumerate(zip(agents, sw_spec, strict=True)):
            sw = _chain_switches(a, s, n, i)
            with np.errstate(invalid="ignore"):
                k_sw.append(np.where(
                    np.isfinite(sw),
                    np.ceil(sw / dt - tolerances.guard(steps, atol=tolerances.TIME_ATOL)),
                    steps + 1,
                ).astype(np.int64))
    betas = [np.array([m.beta for m in a.modes]) for a in agents]
    dbar = np.array([a.d_bar for a in agents])
    if scenario.disturbance_bound is not None:
        db = np.asarray(scenario.disturbance_bound, dtype=float).reshape(-1)
        db = np.full(na, db[0]) if db.size == 1 else db
        if db.shape != (na,) or not np.all(np.isfinite(db)) or np.any(db < dbar):
            raise field_error(ConfigError, "disturbance_bound",
                              f"must be finite, one number or {na}, each >= the agent's d_bar",
                              scenario.disturbance_bound)
        dbar = db
    u_lo, u_hi = scene.u_bounds

    rng = np.random.default_rng(scenario.seed)
    dist = scenario.disturbance
    if isinstance(dist, str) and dist not in ("uniform", "bang-bang"):
        raise field_error(
            ConfigError, "disturbance", "must be 'uniform', 'bang-bang', a number or a callable", dist
        )

    def disturbance(t: float, xs: np.ndarray, md: np.ndarray) -> np.ndarray:
        if dist == "uniform":
            # lo + (hi − lo) U: the draws of Generator.uniform, one stream for every agent
            return -dbar + (2.0 * dbar) * rng.random((n, na))
        if dist == "bang-bang":
            return np.where(rng.random((n, na)) < 0.5, -dbar, dbar)
        raw = dist(t, xs, md) if callable(dist) else dist
        d = np.asarray(raw, dtype=float)
        if d.ndim <= 1 and na == 1:
            d = as_batch(d, n, "disturbance")[:, None]
        d = np.array(np.broadcast_to(d, (n, na)), dtype=float) if d.ndim <= 2 else d
        if d.shape != (n, na) or not np.all(np.isfinite(d)):
            raise field_error(StateError, "disturbance", f"must be finite, shape ({n}, {na})",
                              d.shape)
        for i in range(na):
            check_range(d[:, i], -dbar[i], dbar[i], f"disturbance[:, {i}]")
        return np.clip(d, -dbar, dbar)

    def desired(t: float, xs: np.ndarray) -> np.ndarray:
        des = scenario.desired_input
        u = as_batch(des(t, xs) if callable(des) else des, n, "desired_input")
        check_range(u, u_lo, u_hi, "desired_input")
        return np.clip(u, u_lo, u_hi)

    observe_fn = loop.observe

    def measured(k: int, xs: np.ndarray) -> np.ndarray:
        if observe_fn is None:
            return xs
        xm = np.asarray(observe_fn(k, xs.copy()), dtype=float)
        if xm.shape != (n, dim) or not np.all(np.isfinite(xm)):
            raise field_error(StateError, "observe(...)", f"must return finite ({n}, {dim})",
                              xm.shape)
        return xm

    from hmhs.detection import SilentRule

    sup = loop.supervisor()
    core = scene.supervisor()  # capture sets and windows of the full scene
    ctl = sensor = None
    if loop.measured:
        if observe_fn is not None:
            raise field_error(ConfigError, "observe", "cannot be combined with a measurement model")
        # sensing, consistent-state filter, monitors and actuation queue (docs/noise.md)
        ctl = loop.measured_controller()
        ctl.reset(n)
        sensor = loop.sensor(n)
        sup = ctl
    if loop.wrap is not None:
        sup = loop.wrap(sup)
    rule_scene = loop.rule_scene()
    rules = [rule_scene.detection_rule(i) if loop.estimation else SilentRule() for i in range(na)]
    online = [OnlineEstimate(est, rule, batch=n)
              for est, rule in zip(scene.estimators, rules, strict=True)]
    zones = scene.zones
    nz = len(zones)

    rec = record
    if rec:
        states = np.empty((n, steps + 1, dim))
        modes_rec = np.empty((n, steps, na), dtype=np.int16)
        est_rec = np.empty((n, steps + 1, na), dtype=np.int16)
        cap_rec = np.zeros((n, steps + 1), dtype=bool)
        win_rec = np.empty((n, steps + 1, nz, 2))
        beta_rec = np.full((n, steps + 1, na), np.nan)
        ud_rec = np.empty((n, steps))
        ua_rec = np.empty((n, steps))
        ov_rec = np.zeros((n, steps), dtype=bool)
        d_rec = np.empty((n, steps, na))

    collision = np.zeros(n, dtype=bool)
    collision_zone = np.full(n, -1, dtype=np.int64)
    collision_time = np.full(n, np.nan)
    overrides = np.zeros(n, dtype=np.int64)
    est_switch = [np.full((n, len(e.modes)), np.nan) for e in scene.estimators]
    mode_switch = [np.full((n, m - 1), np.nan) for m in n_modes]
    rows = np.arange(n)

    def separation(xs: np.ndarray) -> np.ndarray:
        s = np.full(n, np.inf)
        for i, z in zones:
            d0 = np.maximum(z.ego[0] - xs[:, 0], xs[:, 0] - z.ego[1])
            p = xs[:, 2 + 2 * i]
            di = np.maximum(z.agent[0] - p, p - z.agent[1])
            np.minimum(s, np.maximum(d0, di), out=s)
        return s

    min_sep = separation(x)

    def observe(k: int, xs: np.ndarray) -> np.ndarray:
        e = np.empty((n, na), dtype=np.int64)
        if ctl is not None:
            ctl.observe(sensor.observe(xs), sensor.time_index)
            xm = xs  # the controller decides from its box; the probes see the true state
        else:
            xm = measured(k, xs)
        for i, o in enumerate(online):
            if ctl is None:
                e[:, i] = o.update(xm[:, 3 + 2 * i])
            elif ctl.fresh:  # while the first reading is in flight it is seen once
                e[:, i] = o.update(ctl.rule_input(i))
            else:
                e[:, i] = o.indices
            fresh = np.isnan(est_switch[i][rows, e[:, i]])
            est_switch[i][np.flatnonzero(fresh), e[fresh, i]] = k * dt
        return e, xm

    def membership(e: np.ndarray, xs: np.ndarray) -> np.ndarray:
        inside = np.zeros(n, dtype=bool)
        combos, inv = np.unique(e, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        for c, combo in enumerate(combos):
            m = inv == c
            est = tuple(scene.estimators[i].modes[combo[i]] for i in range(na))
            inside[m] = np.asarray(core.capture_set(est).contains(xs[m]), dtype=bool)
        return inside

    def record_beta(k: int) -> None:
        for i, r in enumerate(rules):
            b = getattr(r, "beta", None)
            if b is not None and np.shape(b) == (n,):
                beta_rec[:, k, i] = b

    initial_in = np.zeros(n, dtype=bool)
    for k in range(steps):
        t = k * dt
        e, xm = observe(k, x)
        if k == 0:
            initial_in = membership(e, x)
        if rec:
            states[:, k] = x
            est_rec[:, k] = e
            cap_rec[:, k] = initial_in if k == 0 else membership(e, x)
            ti, to = core.windows_batch(e, x)
            win_rec[:, k, :, 0], win_rec[:, k, :, 1] = ti, to
            record_beta(k)

        if k_sw is not None:
            new_mode = np.stack([np.sum(k >= k_sw[i], axis=1) for i in range(na)], axis=1)
        elif switch_cb is not None:
            new_mode = np.asarray(switch_cb(t, x.copy(), mode.copy()))
            if new_mode.ndim == 1 and na == 1:
                new_mode = new_mode[:, None]
            if new_mode.shape != (n, na) or not np.issubdtype(new_mode.dtype, np.integer):
                raise field_error(ConfigError, "switch_times(...)",
                                  f"must return integer mode indices of shape ({n}, {na})",
                                  new_mode.shape)
            for i in range(na):
                if np.any(new_mode[:, i] < 0) or np.any(new_mode[:, i] >= n_modes[i]) or not np.all(
                    reach[i][mode[:, i], new_mode[:, i]]
                ):
                    raise field_error(ConfigError, f"switch_times(...)[:, {i}]",
                                      f"must be modes reachable from the current ones (Def. 5) "
                                      f"of {agents[i].name}")
            new_mode = new_mode.astype(np.int64)
        else:
            new_mode = mode
        for i in range(na):
            for j in range(n_modes[i] - 1):
                crossed = (new_mode[:, i] > j) & np.isnan(mode_switch[i][:, j])
                mode_switch[i][crossed, j] = t
        mode = new_mode
        d = disturbance(t, x, mode)
        u_des = desired(t, x)
        if sup is not None:
            u, ov = sup.decide_batch(e, xm, u_des)
            u = np.asarray(u, dtype=float)
            ov = np.asarray(ov, dtype=bool)
        else:
            u, ov = u_des, np.zeros(n, dtype=bool)
        x_next = np.empty_like(x)
        x_next[:, 0], x_next[:, 1] = advance(scene.ego, x[:, 0], x[:, 1], np.array(u, dtype=float),
                                             np.full(n, dt))
        acc = np.empty((n, na))
        for i, a in enumerate(agents):
            acc[:, i] = betas[i][mode[:, i]] + d[:, i]
            x_next[:, 2 + 2 * i], x_next[:, 3 + 2 * i] = advance(
                a.dynamics, x[:, 2 + 2 * i], x[:, 3 + 2 * i], acc[:, i], np.full(n, dt))

        for zi, (i, z) in enumerate(zones):
            pa = 2 + 2 * i
            hit = zone_hits(dt, scene.ego, agents[i].dynamics, z.ego, z.agent, x[:, :2],
                            x_next[:, 0], x[:, pa:pa + 2], x_next[:, pa], u, acc[:, i])
            first = hit & ~collision
            collision_time[first] = t
            collision_zone[first] = zi
            collision |= hit
        overrides += ov
        if rec:
            modes_rec[:, k] = mode
            ud_rec[:, k] = u_des
            ua_rec[:, k] = u
            ov_rec[:, k] = ov
            d_rec[:, k] = d
        x = x_next
        np.minimum(min_sep, separation(x), out=min_sep)

    e, _ = observe(steps, x)
    min_sep = np.where(collision, np.minimum(min_sep, 0.0), min_sep)
    result = SceneResult(
        dt=dt, steps=steps, seed=int(scenario.seed), supervised=loop.supervised,
        agent_names=tuple(a.name for a in agents),
        mode_names=tuple(a.mode_names for a in agents),
        estimate_names=scene.estimate_names,
        zones=tuple((i, z.ego, z.agent) for i, z in zones),
        time=np.arange(steps + 1) * dt,
        collision=collision, collision_zone=collision_zone, collision_time=collision_time,
        min_separation=min_sep, overrides=overrides,
        estimate_switch_times=tuple(est_switch), mode_switch_times=tuple(mode_switch),
        initial_in_capture=initial_in, final_state=x.copy(),
        extra={"u_bounds": tuple(scene.u_bounds),
               "estimate_sets": tuple(tuple(est.modes) for est in scene.estimators),
               "ignore_agents": tuple(loop.ignore_agents)},
    )
    if ctl is not None:
        result.sensing = _sensing_record(loop, ctl)
    # per agent: the rule found the readings inconsistent with every mode (set membership)
    result.extra["rule_inconsistent"] = np.stack(
        [np.asarray(getattr(r, "inconsistent", np.zeros(n, dtype=bool)), dtype=bool).reshape(n)
         if np.size(getattr(r, "inconsistent", ())) == n else np.zeros(n, dtype=bool)
         for r in rules], axis=1)
    if rec:
        states[:, steps] = x
        est_rec[:, steps] = e
        cap_rec[:, steps] = membership(e, x)
        ti, to = core.windows_batch(e, x)
        win_rec[:, steps, :, 0], win_rec[:, steps, :, 1] = ti, to
        record_beta(steps)
        result.states, result.modes, result.estimates = states, modes_rec, est_rec
        result.in_capture, result.windows, result.beta = cap_rec, win_rec, beta_rec
        result.u_desired, result.u_applied, result.overridden = ud_rec, ua_rec, ov_rec
        result.disturbance = d_rec
    return result
