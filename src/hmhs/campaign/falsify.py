"""Falsification: search for a collision of the supervised intersection closed loop.

The search runs over a parametrised episode θ ∈ [0, 1]^D (D = 7 + 2K):

- θ0..θ2: p1 ∈ ``p1_range``, v1, v2 ∈ [vmin, vmax];
- θ3, θ4: the initial p2 is put just outside the capture set Ĉ_{a,b,c} of the initial estimate
  (the hardest safe starts): behind it (θ3 < 1/2, vehicle 2 would arrive second) or ahead of it,
  by a margin in ``margin_range`` (m). The p2-section of Ĉ is an interval (the two conditions of
  Prop. 15 are monotone in p2); its ends are found by a grid scan and bisection, keeping the
  non-captured side, and every start is checked to be outside Ĉ;
- θ5, θ6: switch a -> c at t_ac ∈ [0, H], c -> b a delay ∈ [0, H] later, rounded to sampling
  instants (switches happen at step boundaries, ``hmhs.simulate``);
- θ7..: K disturbance segment values w ∈ [−1, 1] (d = scale · d̄ · w, piecewise constant over K
  equal segments of the horizon H), then K segment values of driver 1's desired input in [uL, uH].

Objective: the minimum separation of ``hmhs.simulate`` (L∞ distance in the (p1, p2) plane to the
conflict box, over the samples; −1 for an exact in-step collision), minimised by three stages
sharing one evaluation counter: corners (lattice points: bang-bang disturbance and inputs, switch
times on a grid of step boundaries, extreme initial conditions), Sobol points, then
``scipy.optimize.differential_evolution`` (vectorised over the population). Every evaluation is a
closed-loop simulation; batches are vectorised (``hmhs.campaign.core.run_variant``).

Negative controls: with no supervisor, and with the real disturbance bound enlarged beyond the
model (``disturbance_scale`` > 1: the supervisor and the estimators still assume d̄), the search
must find collisions; the result reports after how many evaluations and seconds.

Scenes (``params = CampaignScene``, N agents): θ holds the ego's position and speed, every
agent's speed and position (uniform in the boxes), which agent j is put just outside the
capture set of the initial joint estimate along its own position (as p2 above, either side, a
margin), each agent's switch times a -> c and c -> b (the adversary times every switch), K
disturbance segments per agent (bang-bang at the corners: adversarial agents) and K input
segments of the ego: D = 5 + 4N + K (N + 1). The scene's negative control is the supervisor
``ignore:<agent>`` (it ignores that agent's zones); the enlarged disturbance is not available.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmhs.campaign.core import SUPERVISORS, check_model, model_context, run_variant
from hmhs.campaign.store import cached
from hmhs.errors import ConfigError, field_error

_BASE = 7


@dataclass(frozen=True)
class FalsificationSpec:
    """Budget and search space of a falsification run.

    Parameters
    ----------
    supervisor : str
        One of ``SUPERVISORS``.
    disturbance_scale : float
        Real disturbance bound = scale × d̄ (> 1 is the model-violation negative control).
    horizon : float
        Simulated time per candidate (s).
    segments : int
        K, pieces of the disturbance and driver-input profiles.
    corners, sobol : int
        Evaluations of the corner and Sobol stages (``sobol`` rounded up to a power of 2).
    de_popsize, de_maxiter : int
        ``differential_evolution`` population multiplier and generations (0 disables it).
    seed : int
    batch : int
        Largest number of candidates simulated in one vectorised call.
    p1_range, margin_range : (float, float)
    stop_at_first : bool
        Stop at the first collision (negative controls: time to find one).
    params : IntersectionParams or CampaignScene
        The model to falsify (required: e.g. ``hmhs.examples.intersection.IntersectionParams()``).
    measurement : hmhs.measurement.ErrorSetting, optional
        Noisy, delayed sensing (docs/noise.md); starts whose first consistent box admits no
        input are not counterexamples.
    """

    supervisor: str = "estimator"
    # (scenes: also "ignore:<agent>", checked against the scene below)
    disturbance_scale: float = 1.0
    horizon: float = 40.0
    segments: int = 6
    corners: int = 1024
    sobol: int = 2048
    de_popsize: int = 8
    de_maxiter: int = 20
    seed: int = 0
    batch: int = 4096
    p1_range: tuple[float, float] = (300.0, 495.0)
    margin_range: tuple[float, float] = (1e-3, 2.0)
    stop_at_first: bool = False
    params: Any = None
    measurement: Any = None

    def __post_init__(self) -> None:
        check_model(self.params)
        if self.supervisor not in SUPERVISORS and not str(self.supervisor).startswith("ignore:"):
            raise field_error(
                ConfigError, "supervisor", f"must be one of {list(SUPERVISORS)}", self.supervisor
            )
        for name in ("segments", "batch"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise field_error(ConfigError, name, "must be a positive integer", v)
        for name in ("corners", "sobol", "de_popsize", "de_maxiter", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise field_error(ConfigError, name, "must be an integer >= 0", v)
        for name in ("disturbance_scale", "horizon"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise field_error(ConfigError, name, "must be finite and > 0", v)
        if round(self.horizon / self.params.dt) < self.segments:
            raise field_error(ConfigError, "horizon", "must hold at least one step per segment", self.horizon)
        for name in ("p1_range", "margin_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise field_error(ConfigError, name, "must be a finite pair low <= high", (lo, hi))
        if self.margin_range[0] <= 0:
            raise field_error(ConfigError, "margin_range", "must be > 0 (capture sets are closed)",
                              self.margin_range)
        from hmhs.campaign.core import CampaignScene

        if isinstance(self.params, CampaignScene):
            if self.params.positions is None:
                raise field_error(ConfigError, "params.positions",
                                  "must be given to falsify a scene (the search box)")
            from hmhs.campaign.core import check_scene_supervisors

            check_scene_supervisors(self.supervisor, self.params.scene)
        elif self.p1_range[1] >= self.params.L1:
            raise field_error(
                ConfigError, "p1_range", f"must end before L1 = {self.params.L1}", self.p1_range
            )

    @property
    def scene(self) -> bool:
        """True when the model is a scene (``CampaignScene``)."""
        from hmhs.campaign.core import CampaignScene

        return isinstance(self.params, CampaignScene)

    @property
    def dim(self) -> int:
        if self.scene:
            n = self.params.scene.n_agents
            return 5 + 4 * n + int(self.segments) * (n + 1)
        return _BASE + 2 * int(self.segments)

    @property
    def steps(self) -> int:
        return round(self.horizon / self.params.dt)


def _boundary_p2(capture: Any, p1: np.ndarray, v1: np.ndarray, v2: np.ndarray, ahead: np.ndarray,
                 lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row, a p2 just outside the captured p2-interval (behind it, or ahead of it).

    Returns ``(p2, has)``: ``has`` is False where no grid point is captured (then p2 = lo).
    """
    x = np.column_stack([p1, v1, np.zeros_like(p1), v2])
    return _boundary(capture, x, np.full(p1.shape[0], 2), ahead, lo, hi)


def _boundary(capture: Any, x: np.ndarray, col: np.ndarray, ahead: np.ndarray, lo: Any,
              hi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per row of states ``x``, a value of coordinate ``col[row]`` just outside the captured
    interval of that coordinate (the other coordinates fixed): behind it or ahead of it.

    Returns ``(value, has)``; ``has`` is False where no grid point is captured (value = lo).
    The section is an interval for an agent's position (the window conditions are monotone in
    it, order preservation); its ends are found by a 257-point scan and 60 bisections.
    """
    n = x.shape[0]
    rows = np.arange(n)
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (n,))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (n,))
    grid = lo[:, None] + np.linspace(0.0, 1.0, 257)[None, :] * (hi - lo)[:, None]
    pts = np.repeat(x[:, None, :], grid.shape[1], axis=1)
    pts[rows, :, col] = grid
    inside = np.asarray(capture.contains(pts), dtype=bool)
    has = inside.any(axis=1)
    m = grid.shape[1]
    first = np.argmax(inside, axis=1)
    last = m - 1 - np.argmax(inside[:, ::-1], axis=1)
    # bisection between a captured grid point and its non-captured neighbour (or the range end)
    p_in = np.where(ahead, grid[rows, last], grid[rows, first])
    p_out = np.where(ahead, grid[rows, np.minimum(last + 1, m - 1)], grid[rows, np.maximum(first - 1, 0)])
    edge = np.where(ahead, last == m - 1, first == 0)
    p_out = np.where(edge, np.where(ahead, hi + 1.0, lo - 1.0), p_out)
    probe = x.copy()
    for _ in range(60):
        mid = 0.5 * (p_in + p_out)
        probe[rows, col] = mid
        c = np.asarray(capture.contains(probe), dtype=bool)
        p_in = np.where(c, mid, p_in)
        p_out = np.where(c, p_out, mid)
    return np.where(has, p_out, lo), has


@dataclass
class Decoded:
    """Candidates decoded from θ (rows): initial states, switch times and profiles."""

    theta: np.ndarray
    initial_state: np.ndarray
    switch_times: np.ndarray
    w: np.ndarray  # (B, K) disturbance segments in [−1, 1]
    u: np.ndarray  # (B, K) driver-input segments


def _decode_scene(spec: FalsificationSpec, th: np.ndarray) -> Decoded:
    """θ -> episodes of a scene of N agents (layout in the module docstring, "Scenes")."""
    p = spec.params
    ctx = model_context(p)
    n_ag = p.scene.n_agents
    box = p.boxes(None)  # (2N+2, 2)
    b = th.shape[0]
    x = np.empty((b, 2 * n_ag + 2))
    x[:, 0] = box[0, 0] + th[:, 0] * (box[0, 1] - box[0, 0])
    x[:, 1] = box[1, 0] + th[:, 1] * (box[1, 1] - box[1, 0])
    for i in range(n_ag):
        pr, vr = box[2 + 2 * i], box[3 + 2 * i]
        x[:, 3 + 2 * i] = vr[0] + th[:, 2 + i] * (vr[1] - vr[0])
        x[:, 2 + 2 * i] = pr[0] + th[:, 2 + n_ag + i] * (pr[1] - pr[0])
    j = np.minimum((th[:, 2 + 2 * n_ag] * n_ag).astype(int), n_ag - 1)  # agent put at the boundary
    ahead = th[:, 3 + 2 * n_ag] >= 0.5
    margin = spec.margin_range[0] + th[:, 4 + 2 * n_ag] * (spec.margin_range[1] - spec.margin_range[0])
    col = 2 + 2 * j
    span = box[col, 1] - box[col, 0]
    edge, has = _boundary(ctx.capture_initial, x, col, ahead, box[col, 0] - span, box[col, 1] + span)
    rows = np.arange(b)
    x[rows, col] = np.where(has, np.where(ahead, edge + margin, edge - margin), x[rows, col])
    dt = p.dt
    base = 5 + 2 * n_ag
    t_ac = np.round(th[:, base:base + 2 * n_ag:2] * spec.horizon / dt) * dt
    t_cb = t_ac + np.round(th[:, base + 1:base + 2 * n_ag:2] * spec.horizon / dt) * dt
    k = int(spec.segments)
    off = 5 + 4 * n_ag
    w = (2.0 * th[:, off:off + k * n_ag] - 1.0).reshape(b, n_ag, k)
    u = p.u_low + th[:, off + k * n_ag:off + k * (n_ag + 1)] * (p.u_high - p.u_low)
    return Decoded(th, x, np.stack([t_ac, t_cb], axis=2), w, u)


def decode(spec: FalsificationSpec, theta: np.ndarray) -> Decoded:
    """Map θ ∈ [0, 1]^D (rows) to episodes (module docstring)."""
    p = spec.params
    th = np.clip(np.atleast_2d(np.asarray(theta, dtype=float)), 0.0, 1.0)
    if th.shape[1] != spec.dim:
        raise field_error(ConfigError, "theta", f"must have {spec.dim} columns", th.shape)
    if spec.scene:
        return _decode_scene(spec, th)
    ctx = model_context(p)
    p1 = spec.p1_range[0] + th[:, 0] * (spec.p1_range[1] - spec.p1_range[0])
    v1 = p.vmin + th[:, 1] * (p.vmax - p.vmin)
    v2 = p.vmin + th[:, 2] * (p.vmax - p.vmin)
    ahead = th[:, 3] >= 0.5
    margin = spec.margin_range[0] + th[:, 4] * (spec.margin_range[1] - spec.margin_range[0])
    edge, _ = _boundary_p2(ctx.capture_initial, p1, v1, v2, ahead, p.L2 - 600.0, p.U2)
    p2 = np.where(ahead, edge + margin, edge - margin)
    dt = p.dt
    t_ac = np.round(th[:, 5] * spec.horizon / dt) * dt
    t_cb = t_ac + np.round(th[:, 6] * spec.horizon / dt) * dt
    k = int(spec.segments)
    w = 2.0 * th[:, _BASE:_BASE + k] - 1.0
    u = p.u_low + th[:, _BASE + k:_BASE + 2 * k] * (p.u_high - p.u_low)
    return Decoded(th, np.column_stack([p1, v1, p2, v2]), np.column_stack([t_ac, t_cb]), w, u)


def evaluate(spec: FalsificationSpec, theta: np.ndarray) -> dict[str, np.ndarray]:
    """Simulate the candidates θ (rows) under ``spec.supervisor``.

    Returns
    -------
    dict
        ``objective`` (min separation; −1 on an exact in-step collision), ``collision``,
        ``min_separation``, ``safe_start`` (x0 outside Ĉ_{a,b,c}; always True by construction).
    """
    p = spec.params
    ctx = model_context(p)
    dec = decode(spec, theta)
    n = dec.initial_state.shape[0]
    steps = spec.steps
    seg = np.minimum((np.arange(steps) * spec.segments) // steps, spec.segments - 1)
    bound = float(spec.disturbance_scale) * p.d_bar
    out = {k: np.empty(n) for k in ("objective", "min_separation")}
    out["collision"] = np.zeros(n, dtype=bool)
    safe = ~np.asarray(ctx.capture_initial.contains(dec.initial_state), dtype=bool)
    out["safe_start"] = safe
    for start in range(0, n, spec.batch):
        sl = slice(start, min(n, start + spec.batch))
        d = bound * dec.w[sl][..., seg]  # scenes: (B, N, S) with bound (N, 1)
        rows = np.ascontiguousarray(dec.u[sl][:, seg].T)

        def desired(t: float, x: np.ndarray, rows: np.ndarray = rows) -> np.ndarray:
            return rows[min(round(t / p.dt), steps - 1)]

        res = run_variant(
            spec.supervisor, ctx, dec.initial_state[sl], dec.switch_times[sl], d, desired,
            spec.horizon, disturbance_bound=bound if spec.disturbance_scale != 1.0 else None,
            seed=spec.seed, measurement=spec.measurement,
        )
        safe[sl] &= ~res["initial_infeasible"]
        out["collision"][sl] = res["collision"]
        out["min_separation"][sl] = res["min_separation"]
    obj = np.where(out["collision"], -1.0, out["min_separation"])
    out["objective"] = np.where(safe, obj, 1e3)  # unsafe starts are not counterexamples
    return out


def _corner_points(spec: FalsificationSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` lattice points: extremes of every coordinate, switch times on a coarse step grid."""
    k = int(spec.segments)
    if spec.scene:
        na = spec.params.scene.n_agents
        levels = [np.array([0.0, 0.5, 1.0])] * (2 + 2 * na)  # ego p, v; agent speeds, positions
        levels += [np.linspace(0.0, 1.0, na, endpoint=False) + 0.5 / na]  # agent at the boundary
        levels += [np.array([0.0, 1.0]), np.array([0.0])]  # side, smallest margin
        levels += [np.linspace(0.0, 1.0, 5)] * (2 * na)  # switch times (adversarial timing)
        levels += [np.array([0.0, 1.0])] * (k * (na + 1))  # bang-bang agents, extreme inputs
        return np.column_stack([lv[rng.integers(0, lv.size, n)] for lv in levels])
    levels: list[np.ndarray] = [np.array([0.0, 0.5, 1.0])] * 3  # p1, v1, v2
    levels += [np.array([0.0, 1.0]), np.array([0.0])]  # side, smallest margin
    levels += [np.linspace(0.0, 1.0, 5)] * 2  # switch times (step boundaries after rounding)
    levels += [np.array([0.0, 1.0])] * (2 * k)  # bang-bang disturbance, extreme inputs
    cols = [lv[rng.integers(0, lv.size, n)] for lv in levels]
    return np.column_stack(cols)


@dataclass
class FalsificationResult:
    """Outcome of one search (JSON-ready via :meth:`to_dict`)."""

    spec: FalsificationSpec
    stages: list[dict[str, Any]]
    evaluations: int
    collisions: int
    first_collision_evaluation: int | None
    first_collision_seconds: float | None
    best_objective: float
    best: dict[str, Any]
    seconds: float

    @property
    def found(self) -> bool:
        return self.collisions > 0

    def to_dict(self) -> dict[str, Any]:
        s = self.spec
        return {
            "supervisor": s.supervisor,
            "disturbance_scale": s.disturbance_scale,
            "measurement": None if s.measurement is None else s.measurement.to_dict(),
            "horizon": s.horizon,
            "segments": s.segments,
            "seed": s.seed,
            "budget": {"corners": s.corners, "sobol": s.sobol, "de_popsize": s.de_popsize,
                       "de_maxiter": s.de_maxiter},
            "evaluations": self.evaluations,
            "collisions": self.collisions,
            "found": self.found,
            "first_collision_evaluation": self.first_collision_evaluation,
            "first_collision_seconds": self.first_collision_seconds,
            "best_objective": self.best_objective,
            "best": self.best,
            "stages": self.stages,
            "seconds": self.seconds,
        }


def falsify(spec: FalsificationSpec, store: Any = None) -> FalsificationResult:
    """Search for a collision: corners, then Sobol points, then differential evolution.

    With ``store`` (a :class:`hmhs.campaign.store.ChunkStore`), every evaluated batch is
    persisted as it finishes, and batches already stored are read back instead of simulated
    (:func:`hmhs.campaign.store.cached`): the search is deterministic given its seed and the
    results, so a resumed search proposes the same candidates and ends with the same result.

    Returns
    -------
    FalsificationResult
        Evaluations and collisions per stage, the first collision (evaluation index and seconds
        since the start), and the best candidate (decoded) with its objective.
    """
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc

    t0 = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    state: dict[str, Any] = {"batches": 0, "evals": 0, "collisions": 0, "first": None, "first_s": None,
                             "best": math.inf, "best_theta": None}
    stages: list[dict[str, Any]] = []

    def run(theta: np.ndarray) -> np.ndarray:
        res = cached(store, state["batches"], theta, lambda: evaluate(spec, theta))
        state["batches"] += 1
        obj = res["objective"]
        hits = np.flatnonzero(res["collision"] & res["safe_start"])
        if hits.size and state["first"] is None:
            state["first"] = state["evals"] + int(hits[0]) + 1
            state["first_s"] = time.perf_counter() - t0
        state["collisions"] += int(hits.size)
        state["evals"] += theta.shape[0]
        j = int(np.argmin(obj))
        if obj[j] < state["best"]:
            state["best"], state["best_theta"] = float(obj[j]), theta[j].copy()
        return obj

    def stage(name: str, fn) -> None:
        if spec.stop_at_first and state["first"] is not None:
            return
        s0, e0, c0 = time.perf_counter(), state["evals"], state["collisions"]
        best = fn()
        stages.append({
            "stage": name, "evaluations": state["evals"] - e0, "collisions": state["collisions"] - c0,
            "best_objective": best, "seconds": time.perf_counter() - s0,
        })

    def corners() -> float:
        if spec.corners == 0:
            return math.inf
        return float(np.min(run(_corner_points(spec, spec.corners, rng))))

    def sobol() -> float:
        if spec.sobol == 0:
            return math.inf
        m = int(math.ceil(math.log2(spec.sobol)))
        pts = qmc.Sobol(d=spec.dim, scramble=True, rng=rng).random_base2(m)
        return float(np.min(run(pts)))

    def de() -> float:
        if spec.de_maxiter == 0 or spec.de_popsize == 0:
            return math.inf
        found = {"best": math.inf}

        def f(x: np.ndarray) -> np.ndarray:  # x: (D, S) with vectorized=True
            obj = run(np.ascontiguousarray(np.atleast_2d(x.T) if x.ndim == 2 else x[None, :]))
            found["best"] = min(found["best"], float(np.min(obj)))
            return obj if x.ndim == 2 else obj[0]

        def stop(intermediate_result: Any) -> bool:
            return bool(spec.stop_at_first and state["first"] is not None)

        differential_evolution(
            f, [(0.0, 1.0)] * spec.dim, popsize=spec.de_popsize, maxiter=spec.de_maxiter,
            rng=np.random.default_rng(rng.integers(2**32)), vectorized=True, updating="deferred",
            polish=False, tol=0.0, callback=stop,
        )
        return found["best"]

    stage("corners", corners)
    stage("sobol", sobol)
    stage("differential_evolution", de)
    best: dict[str, Any] = {}
    if state["best_theta"] is not None:
        dec = decode(spec, state["best_theta"][None, :])
        best = {
            "theta": [float(v) for v in dec.theta[0]],
            "initial_state": [float(v) for v in dec.initial_state[0]],
            "switch_times": np.asarray(dec.switch_times[0]).tolist(),
            "disturbance_segments": np.asarray(
                dec.w[0] * spec.disturbance_scale * spec.params.d_bar).tolist(),
            "input_segments": [float(v) for v in dec.u[0]],
        }
    return FalsificationResult(
        spec=spec, stages=stages, evaluations=state["evals"], collisions=state["collisions"],
        first_collision_evaluation=state["first"], first_collision_seconds=state["first_s"],
        best_objective=state["best"], best=best, seconds=time.perf_counter() - t0,
    )


__all__ = ["Decoded", "FalsificationResult", "FalsificationSpec", "decode", "evaluate", "falsify"]
