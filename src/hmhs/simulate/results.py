"""Results of the closed loop: :class:`SimulationResult` (two vehicles) and :class:`SceneResult`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, field_error


class SimulationResult:
    """The two-vehicle view of a one-agent :class:`SceneResult` (the paper's names, Sec. VIII).

    The closed loop is the scene loop (:func:`hmhs.simulate.simulate_scene`); this facade only
    renames: vehicle 2 is the scene's one agent, so the per-agent arrays lose their agent axis.
    ``summary`` and the conflict times are the scene result's. N episodes, S steps; trajectory
    arrays None unless recorded.

    Attributes
    ----------
    scene : SceneResult
        The result it is a view of.
    time : (S+1,) sample instants t_k = k dt.
    states : (N, S+1, 4) x(t_k).
    modes : (N, S) index (into ``mode_names``) of vehicle 2's mode during [t_k, t_k+1).
    estimates : (N, S+1) index (into ``estimate_names``) of q̂(t_k) after observing x(t_k).
    in_capture : (N, S+1) x(t_k) ∈ Ĉ_{q̂(t_k)}.
    beta : (N, S+1) the detection rule's average acceleration (NaN before a full window).
    u_desired, u_applied, overridden, disturbance : (N, S) per step.
    collision : (N,) any collision, exact between samples. collision_time : (N,) start of the
        first colliding step (NaN if none). min_separation : (N,) see the module docstring.
    overrides : (N,) number of overridden steps. estimate_switch_times : (N, M) first time each
        estimate is held (NaN if never). mode_switch_times : (N, K-1) effective switch times.
    initial_in_capture : (N,) x(0) ∈ Ĉ_{q̂(0)}. final_state : (N, 4).
    extra : dict
        ``conflict1``, ``conflict2``, ``u_bounds``, ``estimate_sets`` of the loop.
    """

    def __init__(self, scene: SceneResult, mode_names: tuple[str, ...], extra: dict) -> None:
        if len(scene.agent_names) != 1:
            raise field_error(ConfigError, "result", "must be a scene result with one agent",
                              len(scene.agent_names))
        self.scene, self.mode_names, self.extra = scene, tuple(mode_names), dict(extra)
        r = scene
        self.dt, self.steps, self.seed, self.supervised = r.dt, r.steps, r.seed, r.supervised
        self.estimate_names = r.estimate_names[0]
        self.time, self.collision, self.collision_time = r.time, r.collision, r.collision_time
        self.min_separation, self.overrides = r.min_separation, r.overrides
        self.estimate_switch_times = r.estimate_switch_times[0]
        self.mode_switch_times = r.mode_switch_times[0]
        self.initial_in_capture, self.final_state = r.initial_in_capture, r.final_state
        self.sensing = r.sensing
        self.states, self.in_capture = r.states, r.in_capture
        self.u_desired, self.u_applied, self.overridden = r.u_desired, r.u_applied, r.overridden

        def agent(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[:, :, 0]

        self.modes = None if r.modes is None else r.modes[:, :, 0].astype(np.int8)
        self.estimates, self.beta, self.disturbance = agent(r.estimates), agent(r.beta), agent(r.disturbance)

    @property
    def episodes(self) -> int:
        """Number of episodes N."""
        return self.scene.episodes

    def conflict_times(self, episode: int = 0) -> dict[str, list[float | None]]:
        """First sample instants at which each vehicle is at/after L_i and after U_i (recorded)."""
        ct = self.scene.conflict_times(episode)[0]
        return {"vehicle1": ct["ego"], "vehicle2": ct[self.scene.agent_names[0]]}

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: per-episode values when N = 1, aggregates otherwise (the scene
        result's, without its sensing account: ``hmhs run`` reports the measurement itself)."""
        out = self.scene.summary()
        out.pop("sensing", None)
        return out


@dataclass
class SceneResult:
    """Recorded closed-loop runs of a scene (n episodes, S steps, N agents, Z zones).

    Attributes
    ----------
    time : (S+1,). states : (n, S+1, 2N+2). modes : (n, S, N) mode index of each agent during
    [t_k, t_k+1). estimates : (n, S+1, N) estimator-mode index of each agent after observing
    x(t_k). in_capture : (n, S+1) true x(t_k) in the capture set of the joint estimate.
    windows : (n, S+1, Z, 2) each zone's agent window (t_in, t_out) from the true state and the
    estimate (Lemma 1 bands; s from t_k). beta : (n, S+1, N) the moving-average acceleration of
    the rules (NaN when none). u_desired, u_applied, overridden : (n, S). disturbance :
    (n, S, N). collision : (n,) exact between samples; collision_zone : (n,) first colliding
    zone (-1 none); collision_time : (n,) start of the first colliding step (NaN none).
    min_separation : (n,) min over zones and samples of max(d_ego, d_agent) (capped at 0 after a
    collision). estimate_switch_times : per agent (n, M_i) first time each estimate is held.
    mode_switch_times : per agent (n, K_i − 1) first time the agent is at or beyond each mode of
    its declared order. initial_in_capture : (n,). final_state : (n, 2N+2).
    sensing : dict or None
        With a measurement model or an envelope (``Scene.measured``): ``model``,
        ``error_policy``, ``error_seed``, ``robust``, and per episode ``initial_infeasible``
        (n,) (the first box admits no input: outside the safety claim), ``infeasible`` (n,)
        (some step's box admitted none), and per episode and agent ``flagged`` (n, N) (left the
        model: monitor or inconsistent box), ``inconsistent`` (n, N), ``violation_count``
        (n, N) (steps failing a monitor test), ``first_violation_time`` (n, N) (NaN none);
        ``violations``: every failed test ``{"agent", "episode", "time", "test"}`` (capped).
    """

    dt: float
    steps: int
    seed: int
    supervised: bool
    agent_names: tuple[str, ...]
    mode_names: tuple[tuple[str, ...], ...]
    estimate_names: tuple[tuple[str, ...], ...]
    zones: tuple[tuple[int, tuple[float, float], tuple[float, float]], ...]
    time: np.ndarray
    collision: np.ndarray
    collision_zone: np.ndarray
    collision_time: np.ndarray
    min_separation: np.ndarray
    overrides: np.ndarray
    estimate_switch_times: tuple[np.ndarray, ...]
    mode_switch_times: tuple[np.ndarray, ...]
    initial_in_capture: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None = None
    modes: np.ndarray | None = None
    estimates: np.ndarray | None = None
    in_capture: np.ndarray | None = None
    windows: np.ndarray | None = None
    beta: np.ndarray | None = None
    u_desired: np.ndarray | None = None
    u_applied: np.ndarray | None = None
    overridden: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    sensing: dict | None = None

    @property
    def episodes(self) -> int:
        return int(self.collision.shape[0])

    def conflict_times(self, episode: int = 0) -> list[dict[str, list[float | None]]]:
        """Per zone: first sample instants at which the ego / the agent is at or after its
        interval's start and strictly after its end."""
        if self.states is None:
            raise field_error(ConfigError, "result", "must be recorded (record=True)")
        out = []
        for i, ego, other in self.zones:
            d: dict[str, list[float | None]] = {}
            for who, col, (lo, hi) in (("ego", 0, ego), (self.agent_names[i], 2 + 2 * i, other)):
                p = self.states[episode, :, col]
                times: list[float | None] = []
                for k in (np.flatnonzero(p >= lo), np.flatnonzero(p > hi)):
                    times.append(round(float(self.time[k[0]]), 9) if k.size else None)
                d[who] = times
            out.append(d)
        return out

    def sensing_summary(self) -> dict[str, Any] | None:
        """JSON-ready account of the measured loop (None without one): the setting, how many
        episodes were initially infeasible, and per agent the model violations (episodes
        flagged, failed steps, first time; with one episode its failed tests)."""
        s = self.sensing
        if s is None:
            return None
        out: dict[str, Any] = {**s["model"], "error_policy": s["error_policy"],
                               "error_seed": s["error_seed"], "robust": s["robust"],
                               "envelopes": s["envelopes"],
                               "initially_infeasible": int(np.sum(s["initial_infeasible"])),
                               "infeasible_steps_seen": int(np.sum(s["infeasible"]))}
        agents = {}
        for i, name in enumerate(self.agent_names):
            first = s["first_violation_time"][:, i]
            hit = np.isfinite(first)
            agents[name] = {"flagged": int(np.sum(s["flagged"][:, i])),
                            "violation_steps": int(np.sum(s["violation_count"][:, i])),
                            "first_violation_time": round(float(np.min(first[hit])), 9)
                            if hit.any() else None}
            if self.episodes == 1:
                agents[name]["violations"] = [
                    {"time": v["time"], "test": v["test"]}
                    for v in s["violations"] if v["agent"] == i][:50]
        out["model_violations"] = agents
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary. N = 1: the keys and values of ``SimulationResult.summary`` of the
        two-vehicle loop (``vehicle1``/``vehicle2`` conflict times); N >= 2: per agent under
        ``"agents"``."""

        def t_or_none(v: float) -> float | None:
            return None if not np.isfinite(v) else round(float(v), 9)

        out: dict[str, Any] = {
            "episodes": self.episodes,
            "steps": self.steps,
            "dt": self.dt,
            "duration": self.steps * self.dt,
            "seed": self.seed,
            "supervised": self.supervised,
            "collision": bool(np.any(self.collision)),
            "collisions": int(np.sum(self.collision)),
            "overrides": int(np.sum(self.overrides)),
            "min_separation": float(np.min(self.min_separation)),
            "initially_safe": int(np.sum(~self.initial_in_capture)),
        }

        def est_times(i: int) -> dict[str, Any]:
            st = self.estimate_switch_times[i]
            if self.episodes == 1:
                return {name: t_or_none(st[0, j]) for j, name in enumerate(self.estimate_names[i])}
            reached = np.isfinite(st)
            return {
                name: {
                    "fraction_reached": float(np.mean(reached[:, j])),
                    "median": t_or_none(np.median(st[reached[:, j], j]))
                    if np.any(reached[:, j]) else None,
                }
                for j, name in enumerate(self.estimate_names[i])
            }

        def mode_times(i: int) -> dict[str, float | None]:
            names = self.mode_names[i]
            return {f"{a}->{b}": t_or_none(self.mode_switch_times[i][0, j])
                    for j, (a, b) in enumerate(zip(names, names[1:], strict=False))}

        single = len(self.agent_names) == 1
        if self.episodes == 1:
            out["collision_time"] = t_or_none(self.collision_time[0])
        if single:
            out["estimate_switch_times"] = est_times(0)
            if self.episodes == 1:
                out["mode_switch_times"] = mode_times(0)
        else:
            out["agents"] = {}
            for i, name in enumerate(self.agent_names):
                entry: dict[str, Any] = {"estimate_switch_times": est_times(i)}
                if self.episodes == 1:
                    entry["mode_switch_times"] = mode_times(i)
                out["agents"][name] = entry
        if self.sensing is not None:
            out["sensing"] = self.sensing_summary()
        if self.episodes == 1:
            out["final_state"] = [float(v) for v in self.final_state[0]]
            if self.states is not None:
                ct = self.conflict_times()
                if single:
                    out["conflict_times"] = {"vehicle1": ct[0]["ego"],
                                             "vehicle2": ct[0][self.agent_names[0]]}
                else:
                    out["conflict_times"] = ct
        return out
