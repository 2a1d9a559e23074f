"""Random episodes of the intersection closed loop: initial states, hidden driver, driver 1.

An :class:`EpisodeDistribution` describes where episodes come from; :func:`sample_episodes` draws
a batch from one ``numpy.random.Generator`` (so a chunk seed fixes the batch, whatever process
draws it). Every supervisor of a campaign runs on the same :class:`EpisodeBatch`.

Vehicle 2's acceleration is βq + d with d = scale · d̄ · w, w in [−1, 1] from one of the profiles

- ``uniform``: w i.i.d. uniform per step;
- ``bang-bang``: w = ±1 i.i.d. per step;
- ``piecewise``: w = ±1 held for geometric holding times of mean ``hold_mean`` seconds;
- ``constant``: one uniform w per episode;
- ``sine``: w = sin(2π t / period + phase), period uniform in ``sine_period``;

chosen per episode with ``disturbance_weights``. The mode chain a -> c -> b switches at sample
instants (``hmhs.simulate`` semantics): the initial mode is drawn with ``initial_mode_weights``,
then the switch a -> c after a time uniform in ``switch_ac`` and c -> b a time uniform in
``switch_cb_delay`` later; ``p_no_switch`` is the chance that a pending switch never happens.

Driver 1's desired input, per episode (``driver_weights``):

- ``constant``: u_d uniform in [uL, uH];
- ``cruise``: u_d = clip(gain (v_target − v1)), v_target uniform in ``cruise_speed``;
- ``random``: piecewise-constant uniform values with geometric holds of mean ``hold_mean``.

Initial states are uniform in the boxes ``p1, v1, p2, v2``; with ``safe_start`` they are
rejection-sampled outside the capture set Ĉ_{a,b,c} of the initial estimate Reach(q̄o) (Lemma 1),
which contains every other capture set of the campaign (Prop. 5 (iv)), so each episode starts
safe for every supervisor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, field_error

DISTURBANCE_PROFILES: tuple[str, ...] = ("uniform", "bang-bang", "piecewise", "constant", "sine")
DRIVER_POLICIES: tuple[str, ...] = ("constant", "cruise", "random")


def checked_pair(name: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise field_error(ConfigError, name, "must be a pair (low, high)", value) from None
    if not (math.isfinite(a) and math.isfinite(b) and a <= b):
        raise field_error(ConfigError, name, "must be finite with low <= high", value)
    if a < lo or b > hi:
        raise field_error(ConfigError, name, f"must lie in [{lo}, {hi}]", value)
    return (a, b)


def _weights(name: str, value: Mapping[str, float], allowed: tuple[str, ...]) -> dict[str, float]:
    if not isinstance(value, Mapping) or not value:
        raise field_error(ConfigError, name, f"must be a non-empty mapping over {list(allowed)}", value)
    out: dict[str, float] = {}
    for key, w in value.items():
        if key not in allowed:
            raise field_error(ConfigError, f"{name}.{key}", f"must be one of {list(allowed)}", key)
        w = float(w)
        if not (math.isfinite(w) and w >= 0):
            raise field_error(ConfigError, f"{name}.{key}", "must be a finite weight >= 0", w)
        out[key] = w
    if sum(out.values()) <= 0:
        raise field_error(ConfigError, name, "weights must not all be 0", value)
    return out


@dataclass(frozen=True)
class EpisodeDistribution:
    """Distribution of campaign episodes (see the module docstring for each field).

    Raises
    ------
    ConfigError
        A range that is not a finite ordered pair, a speed range outside [vmin, vmax] (checked
        when sampling), a probability outside [0, 1], unknown profile or policy names.
    """

    p1: tuple[float, float] = (200.0, 450.0)
    v1: tuple[float, float] = (5.0, 25.0)
    p2: tuple[float, float] = (200.0, 450.0)
    v2: tuple[float, float] = (5.0, 25.0)
    safe_start: bool = True
    initial_mode_weights: tuple[float, float, float] = (0.6, 0.2, 0.2)
    switch_ac: tuple[float, float] = (0.0, 30.0)
    switch_cb_delay: tuple[float, float] = (0.0, 20.0)
    p_no_switch: float = 0.1
    disturbance_weights: Mapping[str, float] = field(
        default_factory=lambda: {"uniform": 1.0, "bang-bang": 1.0, "piecewise": 1.0, "constant": 1.0,
                                 "sine": 1.0}
    )
    hold_mean: float = 2.0
    sine_period: tuple[float, float] = (2.0, 20.0)
    driver_weights: Mapping[str, float] = field(
        default_factory=lambda: {"constant": 1.0, "cruise": 1.0, "random": 1.0}
    )
    cruise_speed: tuple[float, float] = (8.0, 30.0)
    cruise_gain: float = 0.5

    def __post_init__(self) -> None:
        for name in ("p1", "v1", "p2", "v2", "switch_ac", "switch_cb_delay", "sine_period", "cruise_speed"):
            object.__setattr__(self, name, checked_pair(name, getattr(self, name)))
        for name in ("switch_ac", "switch_cb_delay"):
            if getattr(self, name)[0] < 0:
                raise field_error(ConfigError, name, "must be >= 0", getattr(self, name))
        if self.sine_period[0] <= 0:
            raise field_error(ConfigError, "sine_period", "must be > 0", self.sine_period)
        w = tuple(float(x) for x in self.initial_mode_weights)
        if len(w) != 3 or any(not (math.isfinite(x) and x >= 0) for x in w) or sum(w) <= 0:
            raise field_error(
                ConfigError, "initial_mode_weights", "must be 3 finite weights >= 0 (a, c, b), not all 0",
                self.initial_mode_weights,
            )
        object.__setattr__(self, "initial_mode_weights", w)
        if not 0.0 <= float(self.p_no_switch) <= 1.0:
            raise field_error(ConfigError, "p_no_switch", "must lie in [0, 1]", self.p_no_switch)
        for name in ("hold_mean", "cruise_gain"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise field_error(ConfigError, name, "must be finite and > 0", getattr(self, name))
        object.__setattr__(
            self, "disturbance_weights",
            _weights("disturbance_weights", self.disturbance_weights, DISTURBANCE_PROFILES),
        )
        object.__setattr__(
            self, "driver_weights", _weights("driver_weights", self.driver_weights, DRIVER_POLICIES)
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (recorded in metrics.json)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = dict(v) if isinstance(v, Mapping) else (list(v) if isinstance(v, tuple) else v)
        return out


@dataclass
class EpisodeBatch:
    """One batch of episodes, everything drawn in advance (so it can be replayed per supervisor).

    Attributes
    ----------
    initial_state : (N, 4) float
    switch_times : (N, 2) float, a -> c and c -> b (``inf`` = never)
    w : (N, S) float in [−1, 1], normalised disturbance d / (scale · d̄) per step
    driver : (N,) int, index into ``DRIVER_POLICIES``
    driver_value : (N,) float, constant input (``constant``) or target speed (``cruise``)
    driver_profile : (N, S) float, inputs of the ``random`` policy
    profile : (N,) int, index into ``DISTURBANCE_PROFILES``
    """

    initial_state: np.ndarray
    switch_times: np.ndarray
    w: np.ndarray
    driver: np.ndarray
    driver_value: np.ndarray
    driver_profile: np.ndarray
    profile: np.ndarray

    @property
    def size(self) -> int:
        return int(self.initial_state.shape[0])


def _choice(
    rng: np.random.Generator, weights: Mapping[str, float], names: tuple[str, ...], n: int
) -> np.ndarray:
    p = np.array([weights.get(k, 0.0) for k in names], dtype=float)
    return rng.choice(len(names), size=n, p=p / p.sum())


def _held(rng: np.random.Generator, n: int, steps: int, p_switch: float, values: np.ndarray) -> np.ndarray:
    """Piecewise-constant rows: a new segment starts at each step with probability ``p_switch``."""
    seg = np.cumsum(rng.random((n, steps)) < p_switch, axis=1)
    seg[:, 0] = 0
    seg = np.maximum.accumulate(seg, axis=1)
    return np.take_along_axis(values, np.minimum(seg, values.shape[1] - 1), axis=1)


def _hidden(rng: np.random.Generator, dist: EpisodeDistribution, n: int) -> np.ndarray:
    """One agent's hidden driver: initial mode, then the remaining switches of a -> c -> b."""
    q0 = rng.choice(3, size=n, p=np.array(dist.initial_mode_weights) / sum(dist.initial_mode_weights))
    delay_ac = rng.uniform(*dist.switch_ac, n)
    delay_cb = rng.uniform(*dist.switch_cb_delay, n)
    never_ac = rng.random(n) < dist.p_no_switch
    never_cb = rng.random(n) < dist.p_no_switch
    start_a = np.where(never_ac, np.inf, delay_ac)
    t_ac = np.where(q0 == 0, start_a, 0.0)
    t_cb = np.where(never_cb, np.inf, t_ac + delay_cb)  # inf + delay = inf: never leaves a
    t_cb = np.where(q0 == 2, 0.0, t_cb)
    return np.column_stack([t_ac, t_cb])


def _profiles(rng: np.random.Generator, dist: EpisodeDistribution, n: int, steps: int,
              dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One agent's normalised disturbance rows (n, steps) in [−1, 1] and profile indices (n,)."""
    prof = _choice(rng, dist.disturbance_weights, DISTURBANCE_PROFILES, n)
    p_switch = min(1.0, dt / dist.hold_mean)
    t = np.arange(steps) * dt
    w = rng.uniform(-1.0, 1.0, (n, steps))  # uniform
    bang = np.where(rng.random((n, steps)) < 0.5, -1.0, 1.0)
    w = np.where((prof == 1)[:, None], bang, w)
    held = _held(rng, n, steps, p_switch, np.where(rng.random((n, steps)) < 0.5, -1.0, 1.0))
    w = np.where((prof == 2)[:, None], held, w)
    const = rng.uniform(-1.0, 1.0, n)
    w = np.where((prof == 3)[:, None], const[:, None], w)
    period = rng.uniform(*dist.sine_period, n)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    sine = np.sin(2 * np.pi * t[None, :] / period[:, None] + phase[:, None])
    w = np.where((prof == 4)[:, None], sine, w)
    return np.clip(w, -1.0, 1.0), prof


def sample_episodes(
    dist: EpisodeDistribution,
    params: Any,
    n: int,
    steps: int,
    rng: np.random.Generator,
    capture_initial: Any | None = None,
) -> EpisodeBatch:
    """Draw ``n`` episodes of ``steps`` sampling periods from ``dist``.

    Parameters
    ----------
    dist : EpisodeDistribution
    params : IntersectionParams or CampaignScene
        Model (speed limits, inputs, dt). With a :class:`hmhs.campaign.core.CampaignScene` of
        N agents every agent gets its own hidden driver and disturbance profile (drawn in agent
        order, after the initial states); for N = 1 the draws are exactly those of the
        two-vehicle model, so a campaign of the paper's scene sees the same episodes.
    n, steps : int
        Episodes and steps per episode.
    rng : numpy.random.Generator
        The only source of randomness (chunk seed).
    capture_initial : Set, optional
        Ĉ of the initial (joint) estimate; required when ``dist.safe_start`` (initial states are
        rejection-sampled outside it).

    Returns
    -------
    EpisodeBatch
        Two-vehicle model: initial_state (n, 4), switch_times (n, 2), w (n, S), profile (n,).
        Scene of N agents: (n, 2N+2), (n, N, 2), (n, N, S), (n, N).

    Raises
    ------
    ConfigError
        Speed ranges outside [vmin, vmax], or rejection sampling that finds no safe state.
    """
    p = params
    # a scene campaign (hmhs.campaign.core.CampaignScene) supplies its own initial-state boxes
    scene = callable(getattr(p, "boxes", None))
    if scene:
        boxes = p.boxes(dist)
        dyns = [p.scene.ego] + [a.dynamics for a in p.scene.agents]
        limits = [(d.vmin, d.vmax) for d in dyns]
        n_agents = p.scene.n_agents
    else:
        boxes = np.array([dist.p1, dist.v1, dist.p2, dist.v2])
        limits = [(p.vmin, p.vmax)] * 2
        n_agents = 1
    for j, (vmin, vmax) in enumerate(limits):
        lo, hi = boxes[2 * j + 1]
        if lo < vmin or hi > vmax:
            name = ("v1", "v2")[j] if boxes.shape[0] == 4 else f"speeds[{j}]"
            raise field_error(ConfigError, name, f"must lie in [vmin, vmax] = [{vmin}, {vmax}]",
                              (float(lo), float(hi)))
    dim = boxes.shape[0]
    x0 = np.empty((0, dim))
    tries = 0
    while x0.shape[0] < n:
        m = max(2 * (n - x0.shape[0]), 64)
        cand = boxes[:, 0] + rng.random((m, dim)) * (boxes[:, 1] - boxes[:, 0])
        if dist.safe_start:
            if capture_initial is None:
                raise field_error(ConfigError, "capture_initial", "is required when safe_start is set")
            cand = cand[~np.asarray(capture_initial.contains(cand), dtype=bool)]
        x0 = np.concatenate([x0, cand])
        tries += 1
        if tries > 50 and x0.shape[0] == 0:
            raise field_error(ConfigError, "EpisodeDistribution", "no initial state outside the capture set")
    x0 = x0[:n]

    switch = np.stack([_hidden(rng, dist, n) for _ in range(n_agents)], axis=1)  # (n, N, 2)
    drawn = [_profiles(rng, dist, n, steps, p.dt) for _ in range(n_agents)]
    w = np.stack([d[0] for d in drawn], axis=1)  # (n, N, S)
    prof = np.stack([d[1] for d in drawn], axis=1)  # (n, N)
    if not scene:
        switch, w, prof = switch[:, 0], w[:, 0], prof[:, 0]

    # driver 1 (the controlled vehicle)
    p_switch = min(1.0, p.dt / dist.hold_mean)
    drv = _choice(rng, dist.driver_weights, DRIVER_POLICIES, n)
    value = np.where(
        drv == 0, rng.uniform(p.u_low, p.u_high, n), rng.uniform(*dist.cruise_speed, n)
    )
    profile = _held(rng, n, steps, p_switch, rng.uniform(p.u_low, p.u_high, (n, steps)))
    return EpisodeBatch(
        initial_state=x0, switch_times=switch, w=w, driver=drv,
        driver_value=value, driver_profile=profile, profile=prof,
    )


def desired_input(batch: EpisodeBatch, params: Any, gain: float, dt: float):
    """Driver 1's policy as a ``(t, states) -> (N,)`` callable for ``hmhs.simulate.Scenario``."""
    lo, hi = params.u_low, params.u_high
    is_const = batch.driver == 0
    is_cruise = batch.driver == 1
    steps = batch.driver_profile.shape[1]
    rows = np.ascontiguousarray(batch.driver_profile.T)  # (S, N): one contiguous row per step

    def policy(t: float, x: np.ndarray) -> np.ndarray:
        k = min(round(t / dt), steps - 1)
        u = rows[k].copy()
        u[is_const] = batch.driver_value[is_const]
        u[is_cruise] = gain * (batch.driver_value[is_cruise] - x[is_cruise, 1])
        return np.clip(u, lo, hi)

    return policy
