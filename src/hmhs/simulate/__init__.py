"""The closed loop, batch first: one loop for every scene (:func:`simulate_scene`).

N episodes run in lockstep (N = 1 is the scalar case); every per-step operation is a NumPy call
on arrays of length N, so the Python work per step does not grow with N. :func:`simulate_scene`
runs a :class:`hmhs.scene.Scene` of any number of agents; :func:`simulate` is the two-vehicle
form of the same loop (``TwoVehicleLoop`` -> a scene with one agent, :func:`two_vehicle_scene`,
run by :func:`simulate_scene`; the result in the two-vehicle :class:`SimulationResult`).

One sampling period [t_k, t_k+1], t_k = k dt, of the loop (Sec. VIII, Fig. 3; two vehicles):

1. the estimator observes x(t_k) (``OnlineEstimate`` + the detection rule, Def. 10) and updates
   its estimate q̂(t_k);
2. the driver of vehicle 1 proposes u_des; the supervisor (eq. (3)-(4), Thm. 2) returns the
   applied u (u_des unless it overrides) from (q̂(t_k), x(t_k)); with no supervisor u = u_des;
3. the hidden driver of vehicle 2 is in mode q_k (mode chain a -> c -> b; a switch takes effect
   at the first sample at or after its switch time) and the disturbance d_k is held constant;
4. both vehicles are advanced exactly (``hmhs.kinematics.advance``, saturation included): vehicle 1
   under the constant input u, vehicle 2 under the constant acceleration β_{q_k} + d_k;
5. a collision is detected exactly between samples: each position is strictly increasing
   (speeds >= vmin > 0), so the set of times in [t_k, t_k+1] at which vehicle i is inside its
   conflict interval is one closed interval, known in closed form under the constant input of the
   step (``hmhs.kinematics.occupancy_window``); the episode collides when the two intersect
   (guard band ``tolerances.guard``, in the direction that reports the collision).

Minimum separation: with d_i = max(L_i − p_i, p_i − U_i) the signed distance of agent i to its
conflict interval (> 0 outside, <= 0 inside), the separation is s = max(d1, d2), i.e. the
L∞ distance in the (p1, p2) plane to the conflict box when outside it; s > 0 iff no collision at
that instant. ``min_separation`` is the minimum of s over the sample instants; because collisions
are checked between samples too, an episode with an in-step collision has its minimum separation
capped at 0 (the continuous-time minimum is then <= 0).
"""

from __future__ import annotations

from hmhs.simulate.common import DisturbancePolicy, InputPolicy, SwitchPolicy, zone_hits
from hmhs.simulate.results import SceneResult, SimulationResult
from hmhs.simulate.scene_loop import SceneScenario, simulate_scene
from hmhs.simulate.two_vehicle import (
    Scenario,
    TwoVehicleLoop,
    separation,
    simulate,
    step_collision,
    two_vehicle_scene,
)

__all__ = [
    "DisturbancePolicy",
    "InputPolicy",
    "Scenario",
    "SceneResult",
    "SceneScenario",
    "SimulationResult",
    "SwitchPolicy",
    "TwoVehicleLoop",
    "separation",
    "simulate",
    "simulate_scene",
    "step_collision",
    "two_vehicle_scene",
    "zone_hits",
]
