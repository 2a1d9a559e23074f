"""The SUMO supervisor under measurement errors and delays (docs/sumo.md).

:class:`MeasuredFallbackController` is :class:`~hmhs.integrations.sumo.supervision.FallbackController`
(estimators, estimate-aware monitor and envelope, keep-clear windows, stop guard, SUMO's stop
overshoot) for readings that carry errors within the bounds of a
:class:`hmhs.measurement.MeasurementModel` (position ``±ē_p``, speed ``±ē_v`` per vehicle, a
sensing delay and an actuation delay, multiples of ``dt``). It decides for every state
consistent with the readings, as :class:`hmhs.supervisor.robust.SceneMeasuredController` does,
whose filter it runs (a subclass, :class:`_SumoBoxFilter`):

1. **Consistent box** (``SceneMeasuredController.observe``): the measurement box ``y ± ē``
   (speeds clipped), propagated from the reading's step to now (the ego under the inputs it was
   given, every foe under the acceleration bounds held at each step: its estimate's, the
   envelope once flagged), intersected with the previous box propagated one step.
2. **Estimators and monitor**: every foe's detection rule is the scene's with the speed error
   (``Scene.detection_rule``: the moving-average threshold lowered by ``2 ē_v / T``, so the
   true mode is never ruled out, docs/noise.md), fed each fresh speed reading once. The monitor
   is the estimate-aware per-step test of ``supervision.EstimateMonitor`` (a reading after the
   previous one must lie between the speeds the bounds used over that step reach from the
   previous reading ``∓ ē_v``, widened by ``ē_v`` and the guard band: never a false alarm for a
   foe inside those bounds, for any error within the bound; :class:`_StepBoundsMonitor`), plus
   the scene loop's ``hmhs.monitor.ModelMonitor`` on the hull of the modes over the detection
   window (the same test over ``W dt``: a speed deficit ``D`` is flagged when
   ``D > 2 ē_v + e_1 − e_0``, so up to ``4 ē_v`` can hide, per step and per window alike; the
   window turns that into a smaller acceleration); the filter adds its own test (a foe's
   measurement box disjoint from its propagated box). A flagged foe is bounded by its envelope
   from then on and its box restarts from the reading.
3. **Decision** (:func:`_box_decision`, one numba kernel): every zone's window over the foe's box
   (``robust.box_zone_windows``: entry from the upper corner under the top of the bounds, exit
   from the lower corner under the bottom), the keep-clear window ``[max(H, t_in⁰), ∞)`` for a
   zone whose foe stops before it from every state of its box (``t_in⁰`` the box's entry time
   under the initial estimate ``{go, yield}``), then the plan decision
   (``plans.decide_kernel``) with the ego's lower corner for the BEFORE constraints and its
   upper corner for the AFTER constraints (order preservation: each constraint then holds on
   the whole box, ``hmhs.supervisor.robust``), the AFTER constraints tested ``STOP_GUARD``
   ahead of the upper corner; fallbacks as ``supervision.guarded_decision``. For a point box
   this is FallbackController's decision, call for call.

**SUMO's stop overshoot with noisy readings.** SUMO's ego is ahead of the model's by ``Δ >= 0``,
which grows only in a step where the ego comes to a standstill: from speed ``v`` under ``u < 0``
with ``v + u dt < 0`` SUMO ends the step at ``p + v dt / 2``, the model at ``p + v² / (2|u|)``
(``supervision.stop_overshoot``). The step's increment is

    inc(v) = v dt / 2 − v² / (2|u|)   for 0 <= v < |u| dt,   0 otherwise (and for u >= 0),

continuous, concave on ``[0, |u| dt]``, zero at both ends, largest at ``v = |u| dt / 2``
(``|u| dt² / 8``). FallbackController measures ``Δ`` from SUMO's exact displacements; with
position errors it is not observable, so the controller tracks an interval ``[Δlo, Δhi]``: in
step ``k`` the true ego speed lies in the speed interval ``[v_lo, v_hi]`` of the consistent box
and the applied input ``u`` is known, so ``inc ∈ [min(inc(v_lo), inc(v_hi)),
inc(clip(|u| dt / 2, v_lo, v_hi))]`` (``inc`` rises up to ``|u| dt / 2`` and falls after it,
so its minimum over an interval is at an end and its maximum at the clipped peak), and
``[Δlo, Δhi]`` is the sum of these intervals. The filter works in the model's coordinates:
the ego's position reading ``y`` of step ``j`` (true ``p_model + Δ(j) + e``, ``|e| <= ē_p``)
gives ``p_model ∈ [y − ē_p − Δhi(j), y + ē_p − Δlo(j)]``, i.e. the reading shifted by the
middle of ``[Δlo, Δhi]`` with the bound widened by its half width. Speeds are unaffected (SUMO
and the model agree on them). So the box contains the model's state (sound, and recursive
feasibility holds for the model's ego as in ``robust``), and the real ego is at ``p_model + Δ``
with ``Δ ∈ [0, Δhi]``: the ego zones start ``gap`` earlier (``fourway_setup``: two standstills'
worth), so while ``Δhi <= gap`` the real ego is inside a zone only when the model's ego is inside
the widened one. ``gap_exceeded`` counts the steps with ``Δhi > gap`` (no guarantee claimed
there). With exact readings the interval is a point, Δ as FallbackController measures it (up to
rounding).

**Standstill rules** (``reanchor=True``; the box form of FallbackController's, plus holding).
``Δ`` only grows, one overshoot per standstill, and the widening covers two.

- *Stop at the step's end*: where the decided input ``u`` stops every ego state of the decision
  box inside the step (``v_hi + u dt < 0``), ``u' = −v_hi/dt`` is applied if it passes the
  decision itself (guarded, not overridden). Every state of the box then stops inside the step
  too, SUMO at ``p + v dt/2``, the model at ``p + v² dt / (2 v_hi)``: the overshoot is
  ``v dt/2 (1 − v/v_hi) <= dt (v_hi − v_lo)/2`` for ``v >= v_hi/2``, 0 for exact readings
  (``overshoot_interval`` bounds it from the box). It fails at a binding stop (the plan stops
  the upper corner ``STOP_GUARD`` before a widened zone: stopping later is not admissible).
- *Re-anchoring*: at a step with ``|Δ| > STOP_GUARD`` the box in SUMO's coordinates (ego
  position ``+ [Δlo, Δhi]``: it contains SUMO's ego) is decided first; if an input passes the
  guarded test for the whole of it, that decision is taken and SUMO's position at this step
  becomes the origin of the model's coordinates (``Δ = 0`` from here; a reading still in flight
  from before gets the opposite shift). Sound: the new box contains the state in the new
  coordinates and the input is admissible for it, and recursive feasibility runs on from there.
  It cannot succeed at a binding stop either (SUMO's ego is then inside the widened zone), so it
  resets ``Δ`` between standstills (e.g. while the ego moves on to the next zone), not at them.
- *Holding*: at a binding stop the box keeps shrinking as readings come in, which frees a few
  millimetres in front of its upper corner, and the plain decision lets the ego creep on to the
  next binding stop, each creep adding an overshoot (a 500-episode campaign at 25 cm / 0.05 m/s
  had an episode with four creeps, Δ = 16.3 mm > gap, before this rule). So while the ego is at
  rest in the whole box, ``Δ`` cannot be re-anchored and the driver wants to go, the controller
  holds it (``u = 0``: at rest in SUMO and in the model, no overshoot) where that is admissible,
  until the re-anchored box admits the move (``held`` counts those steps). Holding is one
  admissible input among others: soundness is unchanged, it costs those millimetres.

**Assumptions of the guarantee** (stated here, docs/sumo.md): every reading error within the
bounds; the foes' accelerations within the bounds used (estimate, envelope after a flag; the
monitor catches some violations, not all); the first decision box admits an input
(``initial_infeasible`` otherwise); ``Δhi <= gap``; SUMO's ego moves as the model but for the
stop overshoot (``ego_inconsistent`` records a reading the model cannot explain). From a state
inside the capture set of the box no guarantee is claimed (``in_capture``).

:func:`controller` builds the controllers of a campaign with a measurement setting, including
the negative control ``hmhs-ignore-errors`` (FallbackController fed the noisy readings as if they
were the state, speeds clipped onto their range); :func:`sensor` the noisy, delayed readings of
one episode.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs._jit import njit
from hmhs.errors import ConfigError, StateError, field_error
from hmhs.integrations.sumo.supervision import (
    ENVELOPE,
    MODES,
    STOP_GUARD,
    FallbackController,
    SumoStep,
    guarded_decision,
)
from hmhs.monitor import ModelMonitor
from hmhs.supervisor.robust import SceneMeasuredController, box_zone_windows

__all__ = [
    "MEASURED_SUPERVISORS",
    "MeasuredFallbackController",
    "controller",
    "episode_error_seed",
    "overshoot_interval",
    "sensor",
]

#: Supervisors of a campaign with a measurement setting (``none`` is the nominal driver alone;
#: ``hmhs-ignore-errors`` the negative control).
MEASURED_SUPERVISORS: tuple[str, ...] = ("hmhs", "unaware", "hmhs-ignore-errors", "none")


def overshoot_interval(v_lo: float, v_hi: float, u: float, dt: float) -> tuple[float, float]:
    """Bounds of SUMO's stop overshoot in one step, for an ego speed in ``[v_lo, v_hi]`` under
    the input ``u`` (module docstring: ``inc(v) = v dt/2 − v²/(2|u|)`` for ``v < |u| dt``)."""
    if u >= 0.0:
        return 0.0, 0.0
    a = -float(u)

    def inc(v: float) -> float:
        return v * dt / 2.0 - v * v / (2.0 * a) if 0.0 <= v < a * dt else 0.0

    peak = min(max(a * dt / 2.0, v_lo), v_hi)
    return min(inc(v_lo), inc(v_hi)), inc(peak)


class _StepBoundsMonitor(ModelMonitor):
    """``ModelMonitor``'s per-step test against the acceleration bounds the supervisor used over
    the step that ends at the fresh reading (the estimate-aware test of
    ``supervision.EstimateMonitor``, with the speed error): a yielder that sets off again stays
    inside the hull of the modes but leaves ``{yield}``. ``owner.step_bounds()`` gives those
    bounds ``(batch, N, 2)``, or None before the first step. ``hull``: the scene loop's monitor
    of the agent (the hull of its mode bands, per step and over a window of ``W`` steps: what the
    errors can hide, up to ``4 ē_v`` of speed, is then spread over ``W dt`` instead of ``dt``);
    a foe failing either is flagged."""

    def __init__(self, dynamics: Any, dt: float, speed_error: float, owner: Any, agent: int,
                 hull: ModelMonitor) -> None:
        super().__init__(dynamics, [(0.0, 0.0)], dt, speed_error=speed_error, window=1)
        self._owner, self._agent, self._hull = owner, int(agent), hull

    def reset(self, batch: int) -> None:
        super().reset(batch)
        if hasattr(self, "_hull"):
            self._hull.reset(batch)

    def update(self, speeds: Any, time: float) -> np.ndarray:
        b = self._owner.step_bounds()
        if b is not None:
            self.a_lo, self.a_hi = b[:, self._agent, 0], b[:, self._agent, 1]
        was = self.violated.copy()
        super().update(speeds, time)
        self._hull.update(speeds, time)
        self.violated |= self._hull.violated
        new = self.violated & ~was
        self.first_time[new & np.isnan(self.first_time)] = float(time)
        return new

    def records(self) -> list[dict[str, Any]]:
        hull = [{**r, "test": f"hull {r['test']}"} for r in self._hull.records()]
        return sorted(super().records() + hull, key=lambda r: (r["episode"], r["time"]))


class _SumoBoxFilter(SceneMeasuredController):
    """``SceneMeasuredController`` (filter, delays, queue) with the estimate-aware monitor and
    the SUMO decision (:func:`_box_decision`) of :class:`MeasuredFallbackController`."""

    def __init__(self, owner: MeasuredFallbackController, supervisor: Any, model: Any, bands: Any,
                 envelopes: Any, window_steps: int) -> None:
        self._owner = owner
        super().__init__(supervisor, model, bands, envelopes, window_steps=window_steps, robust=True)
        self._order = None  # never the two-agent kernels: the SUMO decision for every N
        self.margins = True

    def reset(self, batch: int) -> None:
        super().reset(batch)  # the hull monitors of the scene loop, wrapped:
        self.monitors = [_StepBoundsMonitor(dyn, self.dt, float(self.e_v[i + 1]), self, i, hull)
                         for i, (dyn, hull) in enumerate(zip(self.sup.agents, self.monitors, strict=True))]
        for mon in self.monitors:
            mon.reset(self.batch)

    def step_bounds(self) -> np.ndarray | None:
        """Bounds ``(batch, N, 2)`` held over the step from the previous fresh reading to the
        one being observed (the reading of step ``j`` closes step ``j − 1``)."""
        s = (self._last_index - 1) - (self.k - len(self._bounds))
        return self._bounds[s] if 0 <= s < len(self._bounds) else None

    def decide_boxes(self, bounds: np.ndarray, lo: np.ndarray, hi: np.ndarray, ud: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self._owner._decide_boxes(bounds, lo, hi, ud)


class MeasuredFallbackController:
    """FallbackController for readings with errors within a measurement model (module docstring).

    ``reset()`` / ``step(x_measured, u_desired)`` as :class:`FallbackController`; the result has
    ``u``, ``overridden``, ``estimate`` (flagged foes: the envelope estimate), ``in_capture``
    (no input admissible for the whole decision box: eq. (4)), ``margin`` (s), ``flags`` (per
    foe: flagged so far, by the monitor or the filter), ``delta`` (``Δhi``, the bound of SUMO's
    stop overshoot) and ``delta_lo``.

    Parameters
    ----------
    scene : hmhs.scene.Scene
        ``fourway_setup().scene`` (or ``unaware_scene``); its measurement model is replaced by
        ``model`` for the detection rules.
    model : hmhs.measurement.MeasurementModel
        Error bounds (4 vehicles, ego first) and delays.
    envelopes : sequence of (low, high)
        Per foe, the bounds after a flag (``calibration.envelope``).
    ego_vmax : float
        The applied input is capped so that every ego speed of the decision box stays at most
        ``ego_vmax`` (SUMO does not saturate a speed-mode-0 vehicle; the model does).
    gap : float
        The ego zones' widening (m): steps with ``Δhi > gap`` are counted in ``gap_exceeded``.
    keep_clear : bool
        The keep-clear windows (FallbackController).
    reanchor : bool
        The standstill rules (module docstring): stop at the step's end, re-anchoring, holding.
    """

    def __init__(self, scene: Any, model: Any, envelopes: Any, ego_vmax: float, gap: float,
                 keep_clear: bool = True, reanchor: bool = True) -> None:
        from hmhs.estimator import OnlineEstimate

        self.scene = _measured_scene(scene, model)
        self.sup = scene.supervisor()
        n = scene.n_agents
        bands = [[(m.beta - a.d_bar, m.beta + a.d_bar) for m in a.modes if m.name in MODES]
                 for a in scene.agents]
        window = tolerances.steps_of(scene.window, scene.dt) or 1  # the scene checked it
        self._filter = _SumoBoxFilter(self, self.sup, model, bands, [tuple(e) for e in envelopes], window)
        self._online = [OnlineEstimate(e, self.scene.detection_rule(i), batch=1)
                        for i, e in enumerate(self.scene.estimators)]
        self.full = frozenset((*MODES, ENVELOPE))
        self.ego_vmax = float(ego_vmax)
        self.gap = float(gap)
        self.keep_clear = bool(keep_clear)
        self.reanchor = bool(reanchor)
        self.horizon = float(scene.horizon)
        self.dt = float(scene.dt)
        self._ep0 = float(self._filter.e_p[0])
        kc = self.sup.kernel_arrays()
        self._kc = kc
        self._init_bounds = self.sup.accel_rows(self.sup.estimate_index(scene.initial_estimate))
        nz = len(self.sup.zones)
        self._scratch = (np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nz),
                         np.empty(nz, dtype=np.bool_), np.empty(nz, dtype=np.int64),
                         np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64))
        self._n = n
        # per foe, the end of its last zone (a foe past it from every state of its box is done)
        za, zones = kc["zone_agent"], kc["zones"]
        self._foe_done_at = np.array([zones[za == i, 3].max() for i in range(n)])
        self.reset()

    def reset(self) -> None:
        for o in self._online:
            o.reset()
        self._filter.reset(1)
        self._filter.e_p[0] = self._ep0
        # sums of the overshoot bounds of steps 0..k-1 (lower, upper), and the anchor: the step
        # whose SUMO position the model's coordinates start from (Δ = 0 there)
        self._cum: list[tuple[float, float]] = [(0.0, 0.0)]
        self.anchor = 0
        self.reanchored = 0
        self.held = 0
        self.clamp_steps = 0
        self.overshoot_steps = 0
        self._shift: tuple[float, float] | None = None
        self.k = 0
        self.capped = 0
        self.gap_exceeded = 0
        self.max_delta = 0.0
        self.keep_clear_steps = 0
        self.guard_steps = 0
        self.box: tuple[np.ndarray, np.ndarray] | None = None
        self._inc_seen = np.zeros(self._n, dtype=bool)
        self._inc_done = np.zeros(self._n, dtype=bool)  # inconsistent only once past its zones

    def delta(self, j: int) -> tuple[float, float]:
        """``[Δlo, Δhi]`` at step ``j`` relative to the anchor: SUMO's ego position minus the
        model's in the current coordinates (for a step before the anchor, a reading still in
        flight, minus the overshoots from ``j`` to the anchor)."""
        (cl, ch), (al, ah) = self._cum[j], self._cum[self.anchor]
        return (cl - al, ch - ah) if j >= self.anchor else (ch - ah, cl - al)

    @property
    def ego_inconsistent(self) -> bool:
        """Some ego reading was farther from the model's motion than the bounds and ``[Δlo, Δhi]``
        allow (SUMO moved the ego otherwise than derived, or a reading broke its bound)."""
        return bool(self._filter.ego_inconsistent[0])

    @property
    def initial_infeasible(self) -> bool:
        return bool(self._filter.initial_infeasible[0])

    def _decide_boxes(self, bounds: np.ndarray, lo: np.ndarray, hi: np.ndarray, ud: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The filter's decision hook for the one decision box (the standstill rules of the class
        docstring): re-anchoring, else holding at a binding stop, else :func:`_box_decision`;
        then the speed cap and the stop at the step's end."""
        dlo, dhi = self.delta(self.k)
        self._shift = None
        if self.reanchor and max(abs(dlo), abs(dhi)) > STOP_GUARD:
            # the box in SUMO's coordinates (a shift of the ego's positions commutes with the
            # propagation over the actuation delay), decided first
            slo, shi = lo.copy(), hi.copy()
            slo[0, 0] += dlo
            shi[0, 0] += dhi
            d = self._box_decide(bounds, slo, shi, float(ud[0]))
            if not d[3]:
                self._shift = (dlo, dhi)
                return self._finish(d, bounds, slo, shi)
            if hi[0, 1] == 0.0 and ud[0] > 0.0:
                d = self._box_decide(bounds, lo, hi, 0.0)
                if not d[1] and d[2] >= 0.0:
                    self.held += 1
                    return self._finish((d[0], True, *d[2:]), bounds, lo, hi)
        return self._finish(self._box_decide(bounds, lo, hi, float(ud[0])), bounds, lo, hi)

    def _box_decide(self, bounds: np.ndarray, lo: np.ndarray, hi: np.ndarray, ud: float
                    ) -> tuple[float, bool, float, bool, bool]:
        kc = self._kc
        return _box_decision(
            kc["e"], kc["tol"], kc["agents"], kc["zone_agent"], kc["zones"], bounds[0],
            self._init_bounds, lo[0], hi[0], self.horizon, self.keep_clear, ud, self.dt,
            kc["kind"], kc["horizon_steps"], kc["resolution"], STOP_GUARD, *self._scratch)

    def _finish(self, d: tuple[float, bool, float, bool, bool], bounds: np.ndarray, lo: np.ndarray,
                hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The speed cap, then the stop at the step's end: where the input stops every ego state
        of the box inside the step, ``u' = −v_hi/dt`` if it passes the decision itself."""
        u, o, m, guarded, hit = d
        self.guard_steps += bool(guarded)
        self.keep_clear_steps += bool(hit)
        v_hi = float(hi[0, 1])
        cap = (self.ego_vmax - v_hi) / self.dt
        if u > cap:  # emulate the model's speed saturation at vmax for every speed of the box
            u = cap
            self.capped += 1
        if self.reanchor and v_hi > 0.0 and v_hi + u * self.dt < 0.0:
            u2 = -v_hi / self.dt
            d2 = self._box_decide(bounds, lo, hi, u2)
            if not d2[3] and not d2[1]:
                u = u2
                self.clamp_steps += 1
            else:
                self.overshoot_steps += 1
        return np.array([u]), np.array([bool(o)]), np.array([m >= 0.0]), np.array([m])

    def step(self, x_measured: Any, u_desired: float) -> Any:
        f = self._filter
        y = np.array(x_measured, dtype=float).reshape(1, -1)
        if y.shape[1] != self.scene.state_dim:
            raise field_error(StateError, "x_measured", f"must have {self.scene.state_dim} entries",
                              y.shape)
        ud = float(u_desired)
        ul, uh = self.sup.u_bounds
        if not ul <= ud <= uh:
            raise field_error(StateError, "u_desired", f"must be in [{ul}, {uh}]", ud)
        # the ego's reading into the model's coordinates: p_model = y - Δ(j), Δ(j) in [lo, hi]
        dlo, dhi = self.delta(max(f.k - f.m, 0))
        y[0, 0] -= 0.5 * (dlo + dhi)
        f.e_p[0] = self._ep0 + 0.5 * (dhi - dlo)
        f.observe(y)
        if f.fresh:
            for i, o in enumerate(self._online):
                o.update(f.rule_input(i))
        est = [o.estimates[0] for o in self._online]
        idx = self.sup.estimate_index(est)[None, :]
        box = (f.lo[0], f.hi[0])  # the consistent box of this step (model coordinates)
        # flags: the monitor's, and the filter's inconsistent boxes except those first found once
        # the foe had passed its zones (a foe that has left the network keeps its last reading,
        # which the filter finds inconsistent; decisions are unaffected: its zones are inactive)
        used = f.flagged()[0]  # what the decision bounds by the envelope
        inc = f.inconsistent[0]
        self._inc_done |= inc & ~self._inc_seen & (box[0][2::2] > self._foe_done_at)
        self._inc_seen |= inc
        flags = np.array([m.violated[0] for m in f.monitors]) | (inc & ~self._inc_done)
        u, ov = f.decide_batch(idx, None, np.array([ud]))
        u = float(u[0])
        margin = float(f.last_margin[0])
        if self._shift is not None:  # re-anchored: this step's box in SUMO's coordinates
            f.lo[0, 0] += self._shift[0]
            f.hi[0, 0] += self._shift[1]
            self.anchor = self.k
            self.reanchored += 1
        d_now = self.delta(self.k)
        self.box = (f.lo[0].copy(), f.hi[0].copy())
        # SUMO's stop overshoot of this step, from the box's ego speeds and the applied input
        ilo, ihi = overshoot_interval(float(box[0][1]), float(box[1][1]), u, self.dt)
        c = self._cum[-1]
        self._cum.append((c[0] + ilo, c[1] + ihi))
        if d_now[1] > self.gap:
            self.gap_exceeded += 1
        self.max_delta = max(self.max_delta, d_now[1])
        self.k += 1
        est_out = tuple(self.full if used[i] else est[i] for i in range(self._n))
        return SumoStep(u, bool(ov[0]), est_out, margin < 0.0, margin, flags.copy(), d_now[1],
                        d_now[0])


_SCENES: dict[tuple[int, Any], Any] = {}


def _measured_scene(scene: Any, model: Any) -> Any:
    """The scene with ``model`` as its measurement model (its detection rules allow for ``ē_v``);
    one per (scene, model) and process (the scene is validated once)."""
    key = (id(scene), model)
    if key not in _SCENES:
        _SCENES[key] = (scene, dataclasses.replace(scene, measurement=model))
    return _SCENES[key][1]


@njit(cache=True)
def _box_decision(e, tol, agents, zone_agent, zones, bounds, init_bounds, lo, hi, horizon,
                  keep_clear, ud, dt, kind, S, res, guard, t_in, t_out, t_in0, t_out0, act, s_lo,
                  s_hi, fl):
    """``(u, overridden, margin, guarded, keep_clear_hit)`` for the box ``[lo, hi]`` (module
    docstring, item 3): box windows (bounds ``(N, 2)`` per foe), keep-clear windows from the box
    windows under ``init_bounds``, the decision with the AFTER constraints tested ``guard`` ahead
    of the ego's upper corner and the BEFORE constraints at its lower corner; if no input passes
    that, full braking if it passes the plain box test, else the plain box decision."""
    box_zone_windows(agents, zone_agent, zones, bounds, lo, hi, t_in, t_out)
    hit = False
    if keep_clear:
        for z in range(zones.shape[0]):
            if t_in[z] == math.inf and t_out[z] == math.inf:  # stops before it, whole box
                if not hit:
                    box_zone_windows(agents, zone_agent, zones, init_bounds, lo, hi, t_in0, t_out0)
                    hit = True
                t_in[z] = max(horizon, t_in0[z])
    u, o, m, guarded = guarded_decision(e, tol, zones, t_in, t_out, lo[0], lo[1], hi[0], hi[1], ud,
                                         dt, kind, S, res, act, s_lo, s_hi, fl, guard)
    return u, o, m, guarded, hit


# ----------------------------------------------------------------------------------------------
# campaign wiring: the supervisors and the sensor of an episode
# ----------------------------------------------------------------------------------------------


class IgnoringErrors:
    """The negative control: :class:`FallbackController` fed the noisy readings as if they were
    the state (speeds clipped onto their ranges, as ``SceneMeasuredController.clipped``). The
    delays are ignored by the decision but not by the vehicle: with an actuation delay of ``a``
    steps the input applied now is the one decided ``a`` steps ago (the desired input of the
    first step while the queue fills), as in the measured loop of ``hmhs.simulate``."""

    def __init__(self, inner: FallbackController, actuation_steps: int = 0) -> None:
        self.inner = inner
        self.actuation_steps = int(actuation_steps)
        dyn = [inner.scene.ego, *(a.dynamics for a in inner.scene.agents)]
        self._vmin = np.array([d.vmin for d in dyn])
        self._vmax = np.array([d.vmax for d in dyn])
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._queue: list[float] | None = None

    def step(self, x_measured: Any, u_desired: float) -> Any:
        x = np.array(x_measured, dtype=float)
        x[1::2] = np.clip(x[1::2], self._vmin, self._vmax)
        r = self.inner.step(x, u_desired)
        if not self.actuation_steps:
            return r
        if self._queue is None:
            self._queue = [float(u_desired)] * self.actuation_steps
        self._queue.append(float(r.u))
        return SumoStep(self._queue.pop(0), r.overridden, r.estimate, r.in_capture, r.margin,
                        r.flags, r.delta, r.delta)


def controller(setup: Any, kind: str, setting: Any) -> Any:
    """The controller ``kind`` of a SUMO episode whose readings follow ``setting``
    (``hmhs.measurement.ErrorSetting``; None: exact readings, ``setup.controller(kind)``).

    ``hmhs`` / ``unaware``: :class:`MeasuredFallbackController` on the scene / the mode-unaware
    scene (with ``setting.robust = False``, the negative control for both);
    ``hmhs-ignore-errors``: FallbackController fed the readings as the state; ``none``: None.
    """
    if setting is None or kind == "none":
        return setup.controller("hmhs" if kind == "hmhs-ignore-errors" else kind)
    if kind not in MEASURED_SUPERVISORS:
        raise field_error(ConfigError, "supervisor",
                          f"must be one of {list(MEASURED_SUPERVISORS)} with a measurement setting", kind)
    if kind == "hmhs-ignore-errors" or not setting.robust:
        return IgnoringErrors(setup.controller("unaware" if kind == "unaware" else "hmhs"),
                              setting.model.delay_steps(setup.dt)[1])
    scene = setup.scene if kind == "hmhs" else setup.unaware_scene
    return MeasuredFallbackController(scene, setting.model, [c.envelope for c in setup.calibration],
                                      setup.ego_vmax, setup.gap)


def episode_error_seed(setting: Any, sumo_seed: int) -> int:
    """The seed of an episode's reading errors, from the setting's seed and the episode's SUMO
    seed (every supervisor of an episode sees the same errors at the same step)."""
    ss = np.random.SeedSequence([int(setting.seed), int(sumo_seed)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def sensor(setting: Any, setup: Any, seed: int) -> Callable[[np.ndarray, int], np.ndarray]:
    """``measure(x_true, k)`` of ``SumoSession.run``: the reading of step ``k``, SUMO's state
    ``m`` steps earlier (the first one while ``k < m``) plus an error of ``setting.policy``
    drawn from ``seed`` (``hmhs.measurement.Sensor``; adversarial square waves of twice the
    detection window). Call it once per step, in order; a fresh one per episode."""
    from hmhs.measurement import Sensor, SensorErrors

    model = setting.model
    n = len(setup.zones) + 1
    errors = None
    if setting.policy is not None:
        period = setting.period or max(2 * round(setup.window / setup.dt), 2)
        errors = SensorErrors(model, n, 1, setting.policy, np.random.default_rng(seed), period)
    s = Sensor(model, setup.dt, errors)

    def measure(x_true: np.ndarray, k: int) -> np.ndarray:
        if k != s.k:
            raise field_error(StateError, "k", f"readings must be taken in order (expected {s.k})", k)
        return s.observe(np.asarray(x_true, dtype=float)[None, :]).reshape(-1)

    return measure
