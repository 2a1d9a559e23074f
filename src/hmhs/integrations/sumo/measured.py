"""The SUMO supervisor under measurement errors and delays (docs/sumo.md).

:class:`MeasuredFallbackController` is :class:`~hmhs.integrations.sumo.supervision.FallbackController`
(estimators, estimate-aware monitor and envelope, keep-clear windows, stop guard, SUMO's stop
overshoot) for readings that carry errors within the bounds of a
:class:`hmhs.measurement.MeasurementModel` (position ``±ē_p``, speed ``±ē_v`` per vehicle, a
sensing delay and an actuation delay, multiples of ``dt``). It decides for every state
consistent with the readings, as :class:`hmhs.supervisor.robust.SceneMeasuredController` does,
with the same compiled filter step and monitor test; the whole step is one numba call
(``_measured_step``), as FallbackController's:

1. **Consistent box** (``hmhs.measurement.consistent_box_kernel``, the filter step of
   ``SceneMeasuredController.observe``): the measurement box ``y ± ē`` (speeds clipped),
   propagated from the reading's step to now (the ego under the inputs it was given, every foe
   under the acceleration bounds held at each step: its estimate's, the envelope once flagged),
   intersected with the previous box propagated one step.
2. **Estimators and monitor**: every foe's detection rule is the scene's with the speed error
   (``Scene.detection_rule``: the moving-average threshold lowered by ``2 ē_v / T``, so the
   true mode is never ruled out, docs/noise.md), fed each fresh speed reading once
   (``hmhs.detection.moving_average_event``). The monitor is the estimate-aware per-step test of
   ``supervision.EstimateMonitor`` (a reading after the previous one must lie between the
   speeds the bounds used over that step reach from the previous reading ``∓ ē_v``, widened by
   ``ē_v`` and the guard band: never a false alarm for a foe inside those bounds, for any error
   within the bound), plus the scene loop's ``hmhs.monitor.ModelMonitor`` test on the hull of
   the modes, per step and over the detection window (both ``hmhs.monitor.band_fits``; over
   ``W dt`` a speed deficit ``D`` is flagged when ``D > 2 ē_v + e_1 − e_0``, so up to ``4 ē_v``
   can hide, per step and per window alike; the window turns that into a smaller
   acceleration); the filter adds its own test (a foe's measurement box disjoint from its
   propagated box). A flagged foe is bounded by its envelope from then on and its box restarts
   from the reading.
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
from hmhs.detection import moving_average_event
from hmhs.errors import ConfigError, StateError, field_error
from hmhs.integrations.sumo.supervision import (
    ENVELOPE,
    MODES,
    STOP_GUARD,
    FallbackController,
    SumoStep,
    guarded_decision,
)
from hmhs.measurement import advance_box_row, consistent_box_kernel, measurement_box
from hmhs.monitor import band_fits
from hmhs.supervisor.robust import box_zone_windows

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


class MeasuredFallbackController:
    """FallbackController for readings with errors within a measurement model (module docstring).

    ``reset()`` / ``step(x_measured, u_desired)`` as :class:`FallbackController` (one numba call
    per step); :meth:`violations` lists the failed monitor tests; the result has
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

    Examples
    --------
    >>> from hmhs.integrations.sumo.measured import MeasuredFallbackController
    >>> from hmhs.integrations.sumo.supervision import fourway_setup
    >>> from hmhs.measurement import MeasurementModel
    >>> s = fourway_setup()
    >>> ctl = MeasuredFallbackController(s.scene, MeasurementModel(0.25, 0.05),
    ...                                  [c.envelope for c in s.calibration], s.ego_vmax, s.gap)
    >>> r = ctl.step([150.0, 10.0, 150.0, 8.0, 150.0, 8.0, 150.0, 8.0], 1.0)
    >>> r.u, bool(r.overridden), r.flags.tolist()
    (1.0, False, [False, False, False])
    >>> [round(float(v), 2) for v in ctl.box[0][:2]], [round(float(v), 2) for v in ctl.box[1][:2]]
    ([149.75, 9.95], [150.25, 10.05])
    """

    def __init__(self, scene: Any, model: Any, envelopes: Any, ego_vmax: float, gap: float,
                 keep_clear: bool = True, reanchor: bool = True) -> None:
        from hmhs.detection import MovingAverageThresholdRule, SilentRule

        self.scene = _measured_scene(scene, model)
        self.sup = sup = scene.supervisor()
        self._n = n = scene.n_agents
        self.dt = dt = float(scene.dt)
        self.horizon = float(scene.horizon)
        self.full = frozenset((*MODES, ENVELOPE))
        self.ego_vmax = float(ego_vmax)
        self.gap = float(gap)
        self.keep_clear = bool(keep_clear)
        self.reanchor = bool(reanchor)
        self.dynamics = (sup.ego, *sup.agents)
        self.e_p, self.e_v = model.errors(n + 1)
        self.m, self.a = model.delay_steps(dt)
        self._ep0 = float(self.e_p[0])
        envs = [tuple(float(v) for v in e) for e in envelopes]
        if len(envs) != n:
            raise field_error(ConfigError, "envelopes", f"must hold one (low, high) per foe ({n})", len(envs))
        # the monitors' model: the hull of every foe's mode bands, per step and over the window
        bands = [[(m.beta - a.d_bar, m.beta + a.d_bar) for m in a.modes if m.name in MODES]
                 for a in scene.agents]
        hull = np.array([(min(lo for lo, _ in b), max(hi for _, hi in b)) for b in bands])
        window = tolerances.steps_of(scene.window, scene.dt) or 1  # the scene checked it
        # detection rules (the scene's with the speed error) as arrays, as FallbackController's
        rules = [self.scene.detection_rule(i) for i in range(n)]
        mas = [r for r in rules if isinstance(r, MovingAverageThresholdRule)]
        if len({r.window_steps for r in mas}) > 1:
            raise field_error(ConfigError, "detection", "must share one window for all agents",
                              sorted({r.window_steps for r in mas}))
        nt = max([len(r.thresholds) for r in mas] + [1])
        th_idx, th_val = np.zeros((n, nt), dtype=np.int64), np.zeros((n, nt))
        th_n, det_guard = np.zeros(n, dtype=np.int64), np.zeros(n)
        for i, r in enumerate(rules):
            if isinstance(r, MovingAverageThresholdRule):
                th_n[i], det_guard[i] = len(r.thresholds), r.guard
                for t, (ev, th) in enumerate(r.thresholds):
                    th_idx[i, t], th_val[i, t] = ev, th
            elif not isinstance(r, SilentRule):
                raise field_error(ConfigError, f"agents[{i}].detection",
                                  "must be a moving-average rule or none for the SUMO controller",
                                  type(r).__name__)
        w = mas[0].window_steps if mas else 1
        ests = self.scene.estimators
        nm = max(len(e.modes) for e in ests)
        ne = max(e.transition_table.shape[1] for e in ests)
        table, rows_map = np.zeros((n, nm, ne), dtype=np.int64), np.zeros((n, nm), dtype=np.int64)
        self._init_idx = np.zeros(n, dtype=np.int64)
        for i, e in enumerate(ests):
            t = e.transition_table
            table[i, : t.shape[0], : t.shape[1]] = t
            rows_map[i, : len(e.modes)] = [sup.estimates[i].index(q) for q in e.modes]
            self._init_idx[i] = e.index(e.initial)
        self._modes = [e.modes for e in ests]
        kc = sup.kernel_arrays()
        za, zones = kc["zone_agent"], kc["zones"]
        d = 2 * (n + 1)
        nz = len(sup.zones)
        # the kernel's state (reset() clears it) and constants; slots of P, C, F below
        self._box = np.zeros((2, 1, d))                      # the consistent box (lo, hi)
        self._inputs = np.zeros((self.m + 1, 1))             # applied ego inputs, last m + 1 steps
        self._bounds = np.zeros((self.m + 1, 1, n, 2))       # foe bounds held, last m + 1 steps
        self._queue = np.zeros(self.a)                       # decided inputs not applied yet
        self._mon_hist = np.zeros((window + 1, n))           # the monitors' fresh speed readings
        self._step_bounds = np.zeros((n, 2))                 # bounds of the estimate-aware test
        self._det_hist = np.zeros((w + 1, n))                # the moving averages' readings
        self._idx = np.zeros(n, dtype=np.int64)              # estimator modes
        self._B = np.zeros((_B_LEN, n), dtype=np.bool_)      # per-foe flags (rows _B_*)
        self._C = np.zeros(_C_LEN, dtype=np.int64)
        self._F = np.zeros(_F_LEN)
        self._out_box = np.zeros((2, d))
        self._P = np.array([dt, self.horizon, self.gap, self.ego_vmax, STOP_GUARD,
                            float(self.keep_clear), float(self.reanchor), mas[0].window if mas else 1.0,
                            self._ep0])
        mon_guard = tolerances.guard  # the monitors' band (ModelMonitor), per foe
        self._AF = np.array([[mon_guard(float(a.vmax), atol=tolerances.EVENT_GUARD) for a in sup.agents],
                             list(self.e_v[1:]), list(det_guard)])
        self._consts = (
            np.array([dyn.params for dyn in self.dynamics], dtype=np.float64),
            np.array([tolerances.POSITION_ATOL + tolerances.REL_TOL * abs(dyn.vmax)
                      for dyn in self.dynamics]),
            np.asarray(self.e_p, dtype=np.float64).copy(), np.asarray(self.e_v, dtype=np.float64).copy(),
            np.array(envs, dtype=np.float64), hull, th_idx, th_val, th_n, table, rows_map,
            np.array([zones[za == i, 3].max() for i in range(n)]),
            sup.accel_rows(sup.estimate_index(scene.initial_estimate)),
            kc["e"], kc["tol"], kc["agents"], za, zones, kc["acc"], int(kc["kind"]),
            int(kc["horizon_steps"]), float(kc["resolution"]),
            np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nz, dtype=np.bool_),
            np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64), np.empty(nz, dtype=np.int64))
        self._est_of: dict[tuple[int, ...], tuple[frozenset[str], ...]] = {}
        self._records: list[dict[str, Any]] = []
        self.reset()

    def reset(self) -> None:
        """Start an episode: estimates at their initial value, no flags, ``Δ = 0``."""
        self._box[:] = 0.0
        self._inputs[:] = 0.0
        self._bounds[:] = 0.0
        self._queue[:] = 0.0
        self._mon_hist[:] = 0.0
        self._step_bounds[:] = 0.0
        self._det_hist[:] = 0.0
        self._idx[:] = self._init_idx
        self._B[:] = False
        self._cum = np.zeros((64, 2))  # grown by step() as the episode goes on
        self._C[:] = 0
        self._C[_C_LAST] = -1
        self._F[:] = 0.0
        self._records = []
        self.box: tuple[np.ndarray, np.ndarray] | None = None

    # counters and state (views of the kernel's arrays)
    k = property(lambda self: int(self._C[_C_K]), doc="Steps taken since :meth:`reset`.")
    anchor = property(lambda self: int(self._C[_C_ANCHOR]),
                      lambda self, v: self._C.__setitem__(_C_ANCHOR, int(v)),
                      doc="The step whose SUMO position the model's coordinates start from.")
    reanchored = property(lambda self: int(self._C[_C_REANCHORED]), doc="Steps re-anchored.")
    held = property(lambda self: int(self._C[_C_HELD]), doc="Steps held at rest (class docstring).")
    clamp_steps = property(lambda self: int(self._C[_C_CLAMP]), doc="Stops at the step's end applied.")
    overshoot_steps = property(lambda self: int(self._C[_C_OVERSHOOT]),
                               doc="Stopping steps where the stop at the step's end did not pass.")
    capped = property(lambda self: int(self._C[_C_CAPPED]), doc="Steps with the input capped.")
    gap_exceeded = property(lambda self: int(self._C[_C_GAP]), doc="Steps with Δhi > gap.")
    keep_clear_steps = property(lambda self: int(self._C[_C_KC]), doc="Steps with a keep-clear window.")
    guard_steps = property(lambda self: int(self._C[_C_GUARD]), doc="Steps whose guarded test failed.")
    max_delta = property(lambda self: float(self._F[_F_MAX_DELTA]), doc="Largest Δhi so far (m).")

    @property
    def ego_inconsistent(self) -> bool:
        """Some ego reading was farther from the model's motion than the bounds and ``[Δlo, Δhi]``
        allow (SUMO moved the ego otherwise than derived, or a reading broke its bound)."""
        return bool(self._B[_B_EGO_INC, 0])

    @property
    def initial_infeasible(self) -> bool:
        return bool(self._B[_B_INIT_INF, 0])

    def delta(self, j: int) -> tuple[float, float]:
        """``[Δlo, Δhi]`` at step ``j`` relative to the anchor: SUMO's ego position minus the
        model's in the current coordinates (for a step before the anchor, a reading still in
        flight, minus the overshoots from ``j`` to the anchor)."""
        (cl, ch), (al, ah) = self._cum[j], self._cum[self.anchor]
        return (cl - al, ch - ah) if j >= self.anchor else (ch - ah, cl - al)

    def violations(self) -> list[dict[str, Any]]:
        """Every failed monitor test: ``{"agent", "time", "test"}`` (``step``: the estimate-aware
        test, ``hull step`` / ``hull window``: the hull of the modes)."""
        return list(self._records)

    def step(self, x_measured: Any, u_desired: float) -> Any:
        y = np.array(x_measured, dtype=np.float64).reshape(-1)
        if y.shape[0] != self.scene.state_dim:
            raise field_error(StateError, "x_measured", f"must have {self.scene.state_dim} entries",
                              y.shape)
        ud = float(u_desired)
        ul, uh = self.sup.u_bounds
        if not ul <= ud <= uh:
            raise field_error(StateError, "u_desired", f"must be in [{ul}, {uh}]", ud)
        k = int(self._C[_C_K])
        if k + 2 > self._cum.shape[0]:  # room for the sums of this step
            self._cum = np.concatenate([self._cum, np.zeros_like(self._cum)])
        out = self._out_box
        code = _measured_step(y, ud, self.m, self.a, self._P, self._AF, *self._consts, self._box,
                              self._inputs, self._bounds, self._queue, self._mon_hist,
                              self._step_bounds, self._det_hist, self._idx, self._B, self._cum,
                              self._C, self._F, out)
        if code == 1:  # y holds the reading in the model's coordinates: name the bad entry
            f = np.array(self.e_p, dtype=float)
            f[0] = self._F[_F_EP0]
            measurement_box(y[None, :], f, self.e_v, self.dynamics, field="x_measured")
            raise field_error(StateError, "x_measured", "must be finite")
        if k == 0 and self.a:  # the queued inputs act before the first decision: safe too
            from hmhs.supervisor.robust import scene_decide_box_batch

            _, pov, _ = scene_decide_box_batch(self._prefix_supervisor(), self._bounds[0],
                                               self._box[0], self._box[1], np.array([ud]))
            self._B[_B_INIT_INF, 0] |= bool(pov[0])
        if self._C[_C_BAD]:
            self._record(k)
        self.box = (out[0].copy(), out[1].copy())
        B = self._B
        key = (*self._idx.tolist(), *B[_B_USED].tolist())
        est = self._est_of.get(key)
        if est is None:
            est = self._est_of[key] = tuple(
                self.full if B[_B_USED, i] else self._modes[i][self._idx[i]] for i in range(self._n))
        F = self._F
        u, margin = float(F[_F_U]), float(F[_F_MARGIN])
        return SumoStep(u, bool(self._C[_C_OVER]), est, margin < 0.0, margin, B[_B_FLAGS].copy(),
                        float(F[_F_DHI]), float(F[_F_DLO]))

    def _record(self, k: int) -> None:
        """The failed monitor tests of this step (rows _B_BAD_* of the kernel's flags)."""
        j = int(self._C[_C_LAST])
        for row, test in ((_B_BAD_STEP, "step"), (_B_BAD_HULL, "hull step"),
                          (_B_BAD_WINDOW, "hull window")):
            for i in np.flatnonzero(self._B[row]):
                self._records.append({"agent": int(i), "time": round(j * self.dt, 9), "test": test})

    def _prefix_supervisor(self) -> Any:
        """The supervisor at step ``a dt`` (plans "u for a dt, then the family at steps a dt"),
        for the initial feasibility of the queued start."""
        from hmhs.supervisor.plans import PlanSupervisor

        s = self.sup
        bounds = []
        for i, keys in enumerate(s.estimates):
            idx = np.zeros((len(keys), self._n), dtype=np.int64)
            idx[:, i] = np.arange(len(keys))
            rows = s.accel_rows(idx)[:, i]
            bounds.append({q: (float(r[0]), float(r[1])) for q, r in zip(keys, rows, strict=True)})
        return PlanSupervisor(s.ego, s.u_bounds, s.agents, s.zones, bounds, self.a * self.dt,
                              family=s.family, horizon=s.horizon)


# the slots of MeasuredFallbackController's kernel state (the layout is this module's)
(_P_DT, _P_HORIZON, _P_GAP, _P_VMAX, _P_GUARD, _P_KEEP_CLEAR, _P_REANCHOR, _P_WINDOW,
 _P_EP0) = range(9)
_AF_MON_GUARD, _AF_EV, _AF_DET_GUARD = range(3)
(_B_VIOLATED, _B_INC, _B_INC_SEEN, _B_INC_DONE, _B_USED, _B_FLAGS, _B_EGO_INC, _B_INIT_INF,
 _B_BAD_STEP, _B_BAD_HULL, _B_BAD_WINDOW, _B_LEN) = range(12)
(_C_K, _C_LAST, _C_ANCHOR, _C_REANCHORED, _C_HELD, _C_CLAMP, _C_OVERSHOOT, _C_CAPPED, _C_GAP,
 _C_KC, _C_GUARD, _C_NMON, _C_NDET, _C_OVER, _C_BAD, _C_LEN) = range(16)
_F_MAX_DELTA, _F_U, _F_MARGIN, _F_DLO, _F_DHI, _F_EP0, _F_LEN = range(7)


@njit(cache=True)
def _overshoot_interval(v_lo, v_hi, u, dt):
    """:func:`overshoot_interval` in a kernel (the same operations)."""
    if u >= 0.0:
        return 0.0, 0.0
    a = -u
    peak = min(max(a * dt / 2.0, v_lo), v_hi)
    i_lo = v_lo * dt / 2.0 - v_lo * v_lo / (2.0 * a) if 0.0 <= v_lo < a * dt else 0.0
    i_hi = v_hi * dt / 2.0 - v_hi * v_hi / (2.0 * a) if 0.0 <= v_hi < a * dt else 0.0
    i_pk = peak * dt / 2.0 - peak * peak / (2.0 * a) if 0.0 <= peak < a * dt else 0.0
    return (i_hi if i_hi < i_lo else i_lo), i_pk


@njit(cache=True)
def _delta(cum, j, anchor):
    """``MeasuredFallbackController.delta(j)``."""
    cl, ch, al, ah = cum[j, 0], cum[j, 1], cum[anchor, 0], cum[anchor, 1]
    if j >= anchor:
        return cl - al, ch - ah
    return ch - ah, cl - al


@njit(cache=True)
def _decide_one(P, acc_b, init_bounds, lo, hi, ud, e, tol, agents, za, zones, kind, S, res, t_in,
                t_out, t_in0, t_out0, act, s_lo, s_hi, fl):
    return _box_decision(e, tol, agents, za, zones, acc_b, init_bounds, lo, hi, P[_P_HORIZON],
                         P[_P_KEEP_CLEAR] > 0.0, ud, P[_P_DT], kind, S, res, P[_P_GUARD], t_in,
                         t_out, t_in0, t_out0, act, s_lo, s_hi, fl)


@njit(cache=True)
def _measured_step(y, ud, m, a, P, AF, prm, slack, e_p, e_v, env, hull, th_idx, th_val, th_n,
                   table, rows_map, foe_done_at, init_bounds, e, tol, agents, za, zones, acc, kind,
                   S, res, t_in, t_out, t_in0, t_out0, act, s_lo, s_hi, fl, box, inputs, bounds,
                   queue, mon_hist, step_bounds, det_hist, idx, B, cum, C, F, out_box):
    """One :meth:`MeasuredFallbackController.step` (module docstring): the reading into the
    model's coordinates, the consistent box (``measurement.consistent_box_kernel``), the
    monitors (``monitor.band_fits``: the estimate-aware step test and the hull's step and window
    tests), the moving averages and estimators (``detection.moving_average_event``), the box
    decision with the standstill rules (:func:`_box_decision`), the actuation queue and the
    overshoot bounds. Returns 1 for a reading that is not finite or whose speed is out of range
    (nothing is decided; ``y`` then holds the shifted reading), else 0."""
    n = agents.shape[0]
    dt = P[_P_DT]
    k = C[_C_K]
    C[_C_BAD] = 0
    # the ego's reading into the model's coordinates: p_model = y - Δ(j), Δ(j) in [lo, hi]
    j = max(k - m, 0)
    dlo, dhi = _delta(cum, j, C[_C_ANCHOR])
    y[0] -= 0.5 * (dlo + dhi)
    e_p[0] = P[_P_EP0] + 0.5 * (dhi - dlo)
    F[_F_EP0] = e_p[0]
    for c in range(y.shape[0]):
        if not math.isfinite(y[c]):
            return 1
    fresh = k == 0 or j > C[_C_LAST]
    C[_C_LAST] = j
    # flags before this reading (an agent newly flagged restarts its box)
    was = np.empty(n, dtype=np.bool_)
    for i in range(n):
        was[i] = B[_B_VIOLATED, i] or B[_B_INC, i]
    if fresh:
        L = min(k, m + 1)
        s = j - 1 - k + L  # the bounds held over the step the reading closes (j − 1)
        nm = C[_C_NMON]
        W = mon_hist.shape[0] - 1
        for i in range(n):
            v = y[3 + 2 * i]
            pr, sl, ev, g = prm[1 + i], slack[1 + i], AF[_AF_EV, i], AF[_AF_MON_GUARD, i]
            if 0 <= s < L:
                step_bounds[i, 0], step_bounds[i, 1] = bounds[s, 0, i, 0], bounds[s, 0, i, 1]
            bs = bh = bw = False
            if nm >= 1:
                prev = mon_hist[(nm - 1) % (W + 1), i]
                bs = not band_fits(pr, sl, prev, v, ev, step_bounds[i, 0], step_bounds[i, 1], dt, g)
                bh = not band_fits(pr, sl, prev, v, ev, hull[i, 0], hull[i, 1], dt, g)
            if W > 1 and nm >= W:
                first = mon_hist[(nm - W) % (W + 1), i]
                bw = not band_fits(pr, sl, first, v, ev, hull[i, 0], hull[i, 1], W * dt, g)
            B[_B_BAD_STEP, i], B[_B_BAD_HULL, i], B[_B_BAD_WINDOW, i] = bs, bh, bw
            if bs or bh or bw:
                B[_B_VIOLATED, i] = True
                C[_C_BAD] = 1
        for i in range(n):
            mon_hist[nm % (W + 1), i] = y[3 + 2 * i]
        C[_C_NMON] = nm + 1
    fb = np.empty((1, n), dtype=np.bool_)
    restart = np.empty((1, n), dtype=np.bool_)
    for i in range(n):
        fb[0, i] = B[_B_VIOLATED, i] or B[_B_INC, i]  # every foe has an envelope
        restart[0, i] = fb[0, i] and not was[i]
    L = min(k, m + 1)
    err = np.empty(y.shape[0])
    for c in range(n + 1):
        err[2 * c], err[2 * c + 1] = e_p[c], e_v[c]
    lo, hi = np.empty((1, y.shape[0])), np.empty((1, y.shape[0]))
    ego_bad = B[_B_EGO_INC, :1]
    agent_bad = np.empty((1, n), dtype=np.bool_)
    for i in range(n):
        agent_bad[0, i] = B[_B_INC, i]
    if not consistent_box_kernel(prm, y.reshape((1, y.shape[0])), err, slack, inputs[:L], bounds[:L], k - j,
                                 fb, env, k > 0, box[0], box[1], restart, dt, lo, hi, ego_bad,
                                 agent_bad):
        return 1
    box[0], box[1] = lo, hi
    for i in range(n):
        B[_B_INC, i] = agent_bad[0, i]
    # the estimators, fed each fresh speed reading once
    if fresh:
        nd = C[_C_NDET]
        w = det_hist.shape[0] - 1
        for i in range(n):
            det_hist[nd % (w + 1), i] = y[3 + 2 * i]
        for i in range(n):
            ev = 0
            if nd >= w:
                _, ev = moving_average_event(y[3 + 2 * i], det_hist[(nd - w) % (w + 1), i],
                                             P[_P_WINDOW], th_idx[i], th_val[i], th_n[i],
                                             AF[_AF_DET_GUARD, i])
            idx[i] = table[i, idx[i], ev]
        C[_C_NDET] = nd + 1
    # flags: the monitor's, and the filter's inconsistent boxes except those first found once the
    # foe had passed its zones (a foe that has left the network keeps its last reading, which the
    # filter finds inconsistent; decisions are unaffected: its zones are inactive)
    for i in range(n):
        inc = B[_B_INC, i]
        B[_B_USED, i] = B[_B_VIOLATED, i] or inc
        if inc and not B[_B_INC_SEEN, i] and lo[0, 2 + 2 * i] > foe_done_at[i]:
            B[_B_INC_DONE, i] = True
        B[_B_INC_SEEN, i] = B[_B_INC_SEEN, i] or inc
        B[_B_FLAGS, i] = B[_B_VIOLATED, i] or (inc and not B[_B_INC_DONE, i])
    # the decision bounds: the estimates', the envelope of a flagged foe
    acc_b = np.empty((n, 2))
    for i in range(n):
        r = rows_map[i, idx[i]]
        if B[_B_USED, i]:
            acc_b[i, 0], acc_b[i, 1] = env[i, 0], env[i, 1]
        else:
            acc_b[i, 0], acc_b[i, 1] = acc[i, r, 0], acc[i, r, 1]
    if k == 0:
        for q in range(a):
            queue[q] = ud
    dl, dh = lo[0].copy(), hi[0].copy()  # the decision box: propagated over the actuation delay
    if a:
        qu = np.empty((a, 1))
        qb = np.empty((a, 1, n, 2))
        for q in range(a):
            qu[q, 0] = queue[q]
            qb[q, 0] = acc_b
        none = np.zeros((1, n), dtype=np.bool_)
        pl, ph = np.empty((1, lo.shape[1])), np.empty((1, lo.shape[1]))
        advance_box_row(prm, lo, hi, 0, qu, qb, 0, a, none, env, dt, pl, ph)
        dl, dh = pl[0], ph[0]
    # the standstill rules, then the speed cap and the stop at the step's end
    dlo, dhi = _delta(cum, k, C[_C_ANCHOR])
    shifted = False
    done = False
    if P[_P_REANCHOR] > 0.0 and max(abs(dlo), abs(dhi)) > P[_P_GUARD]:
        slo, shi = dl.copy(), dh.copy()  # the box in SUMO's coordinates, decided first
        slo[0] += dlo
        shi[0] += dhi
        u, o, mg, guarded, hit = _decide_one(P, acc_b, init_bounds, slo, shi, ud, e, tol, agents, za,
                                             zones, kind, S, res, t_in, t_out, t_in0, t_out0, act,
                                             s_lo, s_hi, fl)
        if not guarded:
            shifted = done = True
            dl, dh = slo, shi
        elif dh[1] == 0.0 and ud > 0.0:
            u, o, mg, guarded, hit = _decide_one(P, acc_b, init_bounds, dl, dh, 0.0, e, tol, agents,
                                                 za, zones, kind, S, res, t_in, t_out, t_in0,
                                                 t_out0, act, s_lo, s_hi, fl)
            if not o and mg >= 0.0:
                C[_C_HELD] += 1
                o = True
                done = True
    if not done:
        u, o, mg, guarded, hit = _decide_one(P, acc_b, init_bounds, dl, dh, ud, e, tol, agents, za,
                                             zones, kind, S, res, t_in, t_out, t_in0, t_out0, act,
                                             s_lo, s_hi, fl)
    if guarded:
        C[_C_GUARD] += 1
    if hit:
        C[_C_KC] += 1
    v_hi = dh[1]
    cap = (P[_P_VMAX] - v_hi) / dt
    if u > cap:  # emulate the model's speed saturation at vmax for every speed of the box
        u = cap
        C[_C_CAPPED] += 1
    if P[_P_REANCHOR] > 0.0 and v_hi > 0.0 and v_hi + u * dt < 0.0:
        u2 = -v_hi / dt
        _, o2, _, g2, _ = _decide_one(P, acc_b, init_bounds, dl, dh, u2, e, tol, agents, za, zones,
                                      kind, S, res, t_in, t_out, t_in0, t_out0, act, s_lo, s_hi, fl)
        if not g2 and not o2:
            u = u2
            C[_C_CLAMP] += 1
        else:
            C[_C_OVERSHOOT] += 1
    if k == 0:
        B[_B_INIT_INF, 0] = not mg >= 0.0
    # the actuation queue and the filter's history (the last m + 1 steps)
    applied = u
    if a:
        applied = queue[0]
        for q in range(a - 1):
            queue[q] = queue[q + 1]
        queue[a - 1] = u
    if L == m + 1:
        for t in range(m):
            inputs[t, 0] = inputs[t + 1, 0]
            bounds[t, 0] = bounds[t + 1, 0]
        L = m
    inputs[L, 0] = applied
    bounds[L, 0] = acc_b
    C[_C_K] = k + 1
    # re-anchored: this step's box in SUMO's coordinates, the model's coordinates start here
    v_lo_now, v_hi_now = lo[0, 1], hi[0, 1]
    if shifted:
        box[0, 0, 0] += dlo
        box[1, 0, 0] += dhi
        C[_C_ANCHOR] = k
        C[_C_REANCHORED] += 1
    d_lo, d_hi = _delta(cum, k, C[_C_ANCHOR])
    for c in range(lo.shape[1]):
        out_box[0, c], out_box[1, c] = box[0, 0, c], box[1, 0, c]
    # SUMO's stop overshoot of this step, from the box's ego speeds and the applied input
    ilo, ihi = _overshoot_interval(v_lo_now, v_hi_now, applied, dt)
    cum[k + 1, 0], cum[k + 1, 1] = cum[k, 0] + ilo, cum[k, 1] + ihi
    if d_hi > P[_P_GAP]:
        C[_C_GAP] += 1
    F[_F_MAX_DELTA] = max(F[_F_MAX_DELTA], d_hi)
    F[_F_U], F[_F_MARGIN], F[_F_DLO], F[_F_DHI] = applied, mg, d_lo, d_hi
    C[_C_OVER] = 1 if o else 0
    return 0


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
