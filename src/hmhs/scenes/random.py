"""Random scenes (tests, benchmarks, campaigns): N agents crossing the ego's path.

Every agent has the three modes of Sec. IV-B (a: accelerate, c: coast, b: brake; chain
a -> c -> b), an estimator like Sec. VIII's (``{a,b,c} -> {b,c} -> {b}``) and the moving-average
events y_cb (threshold 0) and y_b (threshold −d̄); the accelerations are drawn so that the
thresholds satisfy Def. 10 (i) (``β_a >= d̄``, ``β_c >= 0``), which the scene checks when built.
"""

from __future__ import annotations

import numpy as np

from hmhs.kinematics import LongitudinalDynamics
from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

Q1, Q2, Q3 = frozenset({"a", "b", "c"}), frozenset({"c", "b"}), frozenset({"b"})


def chain_agent(name: str, dynamics: LongitudinalDynamics, beta: tuple[float, float, float],
                d_bar: float, zones: tuple[ConflictZone, ...]) -> Agent:
    """An agent with the modes a, c, b (``beta`` in that order), Sec. VIII's estimator and
    moving-average events (thresholds 0 and −d̄)."""
    return Agent(
        name, dynamics, (Mode("a", beta[0]), Mode("c", beta[1]), Mode("b", beta[2])), d_bar,
        zones, transitions={("a", "sigma"): "c", ("c", "sigma"): "b"},
        estimator=EstimatorSpec((Q1, Q2, Q3), ("y_cb", "y_b"),
                                {(Q1, "y_cb"): Q2, (Q1, "y_b"): Q3, (Q2, "y_b"): Q3},
                                names=("{a,b,c}", "{b,c}", "{b}")),
        detection=MovingAverageDetection({"y_cb": 0.0, "y_b": -d_bar}),
    )


def random_scene(seed: int, n_agents: int, *, dt: float = 0.1, window: float = 1.0,
                 vmin: float = 2.0, two_zone_agent: bool = False, family: str | None = None
                 ) -> Scene:
    """A random scene: the ego drives from 0 through ``n_agents`` zones 40-80 m apart.

    Parameters
    ----------
    seed : int
        Generator seed (the scene is a function of it).
    n_agents : int
        N >= 1.
    dt, window : float
        Sampling period and detection window.
    vmin : float
        Minimum speed of every vehicle (0 lets them stop).
    two_zone_agent : bool
        Give the first agent a second zone (it crosses the ego's path twice).
    family : str, optional
        Supervisor plan family (default: the scene's).
    """
    rng = np.random.default_rng(seed)
    ego = LongitudinalDynamics(vmin, 25.0, k1=1.0, k2=float(rng.choice([0.0, 1e-4])), k3=0.0)
    agents = []
    at = 60.0
    for i in range(n_agents):
        d_bar = float(rng.uniform(0.2, 0.4))
        beta = (float(rng.uniform(d_bar, 1.8 * d_bar)), float(rng.uniform(0.0, 0.1)),
                float(-rng.uniform(d_bar * 1.05, 1.8 * d_bar)))
        w0 = float(rng.uniform(6.0, 12.0))
        p_in = float(rng.uniform(80.0, 160.0))
        zones = [ConflictZone((at, at + w0), (p_in, p_in + float(rng.uniform(6.0, 12.0))))]
        if two_zone_agent and i == 0:
            at2 = at + w0 + float(rng.uniform(15.0, 30.0))
            p2 = p_in + float(rng.uniform(40.0, 60.0))
            zones.append(ConflictZone((at2, at2 + w0), (p2, p2 + 8.0)))
        agents.append(chain_agent(f"agent{i + 1}", LongitudinalDynamics(vmin, 25.0), beta, d_bar,
                                  tuple(zones)))
        at = zones[-1].ego[1] + float(rng.uniform(30.0, 70.0))
    return Scene(ego, (-2.0, 1.5), tuple(agents), dt=dt, window=window, family=family,
                 name=f"random-{seed}-{n_agents}")


def conflict_states(scene: Scene, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random states ``(n, 2N+2)`` where every agent reaches its first zone within ±40 % of the
    time the ego (at its current speed) reaches it: states with real conflicts.

    The ego starts in ``[0, 30]`` m at 6-18 m/s; agent speeds are 4-22 m/s (clipped to each
    vehicle's bounds).
    """
    x = np.empty((n, scene.state_dim))
    x[:, 0] = rng.uniform(0.0, 30.0, n)
    x[:, 1] = np.clip(rng.uniform(6.0, 18.0, n), scene.ego.vmin, scene.ego.vmax)
    for i, a in enumerate(scene.agents):
        z = a.zones[0]
        t_ego = (z.ego[0] - x[:, 0]) / x[:, 1]
        v = np.clip(rng.uniform(4.0, 22.0, n), a.dynamics.vmin, a.dynamics.vmax)
        t = t_ego * rng.uniform(0.6, 1.4, n)
        x[:, 2 + 2 * i] = np.maximum(z.agent[0] - v * t, 0.0)
        x[:, 3 + 2 * i] = v
    return x
