"""The model check of SUMO's drivers: :class:`EstimateMonitor`, :func:`leaves_band` and
:func:`violations`.

:func:`violations` checks the calibration on a recorded episode: a foe's step from speed ``v0``
to ``v1`` is tested as in the per-step test of ``hmhs.monitor.ModelMonitor`` (:class:`EstimateMonitor`:
``v1`` must lie between the speeds the lowest and highest acceleration of the band reach from
``v0`` in ``dt``, saturation included, within the guard band and the speed error bound; exact
for SUMO's ballistic update).
A step is a violation of the estimate if it fails the test with the acceleration bounds the
supervisor used for that step (``scene.accel_bounds`` of the estimate: the bounds of
``Reach(q̂)``, Lemma 1), and a violation of every mode if it fails with their hull too (e.g.
SUMO's emergency braking). The controllers of ``hmhs.integrations.sumo.supervision`` apply the
same test online (their compiled step calls :func:`leaves_band`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmhs import tolerances
from hmhs._jit import njit
from hmhs.errors import ModelError, field_error
from hmhs.kinematics import state_after

__all__ = ["MODES", "EstimateMonitor", "leaves_band", "violations"]

#: The modes of every foe, in chain order (go -> yield; calibration module).
MODES: tuple[str, ...] = ("go", "yield")


class EstimateMonitor:
    """Per-step test of every foe's speed reading against the bounds of each estimate.

    The per-step test of :class:`hmhs.monitor.ModelMonitor` (same semantics: a reading ``v1``
    after ``v0`` fits the band ``[lo, hi]`` iff it lies between the speeds
    ``hmhs.kinematics.advance`` reaches from ``v0`` in ``dt`` under ``lo`` and under ``hi``,
    saturation included, widened by the speed error bound and the guard band of
    ``hmhs.tolerances``), evaluated for every foe and every estimator mode ``q̂`` of the scene
    (bands ``scene.accel_bounds[i][q̂]``, the bounds the supervisor uses) in one call per step
    (``ModelMonitor`` holds one band set and would need one call per estimate).
    :meth:`update` returns, per estimator mode, which foes' last step failed; the caller reads
    the entry of the estimate in force.
    One numba kernel per step (``hmhs.kinematics.state_after`` per foe and band, the closed form
    ``advance`` evaluates).
    Needs every foe to share its dynamics and bounds (true for the four-way scene: all foes are
    calibrated from the same types), else ``ModelError``.
    """

    def __init__(self, scene: Any, speed_error: float = 0.0) -> None:
        first = scene.agents[0]
        for i, a in enumerate(scene.agents):
            if a.dynamics != first.dynamics or scene.accel_bounds[i] != scene.accel_bounds[0]:
                raise field_error(ModelError, f"agents[{i}]", "must share dynamics and bounds with agents[0]",
                                  a.name)
        self.n = scene.n_agents
        self.dt = float(scene.dt)
        self.dynamics = first.dynamics
        self.estimates = tuple(scene.accel_bounds[0])
        self._lo = np.array([scene.accel_bounds[0][q][0] for q in self.estimates])
        self._hi = np.array([scene.accel_bounds[0][q][1] for q in self.estimates])
        self._prm = np.array(first.dynamics.params, dtype=np.float64)
        self.speed_error = float(speed_error)
        self.guard = tolerances.guard(float(first.dynamics.vmax), atol=tolerances.EVENT_GUARD)
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None

    def update(self, speeds: np.ndarray, time: float = 0.0) -> dict[frozenset[str], np.ndarray]:
        """Feed the foes' speed readings of one step; per estimate, the foes whose step failed."""
        bad = self.update_rows(speeds)
        return {q: bad[j] for j, q in enumerate(self.estimates)}

    def update_rows(self, speeds: np.ndarray) -> np.ndarray:
        """:meth:`update` as a bool array ``(estimates, N)`` (rows in :attr:`estimates` order)."""
        v = np.asarray(speeds, dtype=float).reshape(self.n)
        prev, self._prev = self._prev, v.copy()
        out = np.zeros((len(self.estimates), self.n), dtype=np.bool_)
        if prev is not None:
            _band_test(self._prm, prev, v, self._lo, self._hi, self.dt, self.speed_error,
                       self.guard, out)
        return out


@njit(cache=True)
def leaves_band(prm, v0, v1, lo, hi, dt, e, guard):
    """Whether the step ``v0 -> v1`` leaves the band ``[lo, hi]``: ``v1`` is not between the
    speeds ``hmhs.kinematics.state_after`` reaches in ``dt`` from ``v0 ∓ e`` under the band's
    bottom and top (saturated), widened by ``e + guard`` (``prm``: k1, k2, k3, vmin, vmax)."""
    k1, k2, k3, vmin, vmax = prm[0], prm[1], prm[2], prm[3], prm[4]
    v_lo = min(max(v0 - e, vmin), vmax)
    v_hi = min(max(v0 + e, vmin), vmax)
    low = state_after(k1 * lo - k3, k2, v_lo, vmin, vmax, dt)[1]
    high = state_after(k1 * hi - k3, k2, v_hi, vmin, vmax, dt)[1]
    return v1 < low - e - guard or v1 > high + e + guard


@njit(cache=True)
def _band_test(prm, prev, v, lo, hi, dt, e, guard, out):
    """``out[j, i]``: foe ``i``'s step ``prev[i] -> v[i]`` leaves band ``j`` (``lo[j], hi[j]``;
    :func:`leaves_band`)."""
    for i in range(v.shape[0]):
        for j in range(lo.shape[0]):
            out[j, i] = leaves_band(prm, prev[i], v[i], lo[j], hi[j], dt, e, guard)


def violations(record: Any, setup: Any) -> dict[str, np.ndarray]:
    """Steps where SUMO's foes left the calibrated model in ``record`` (module docstring).

    ``setup``: the episode's ``FourwaySetup`` (``hmhs.integrations.sumo.supervision``).
    Replays the recorded speeds through :class:`EstimateMonitor`. Returns ``steps`` (N,) failing
    the test of the estimate in force (the initial one, ``{go, yield}``, when the record has no
    estimates), ``hull_steps`` (N,) failing even ``{go, yield}`` (every mode), ``open_steps``
    (N,) estimate failures while the conflict was open (the ego not yet past that foe's zone and
    the foe not past its own), ``flagged`` (N,) whether the controller's monitor flagged the foe,
    and ``mask`` (steps, N) of the estimate failures.
    """
    n = len(setup.zones)
    k = len(record.u)
    x = record.x
    both = frozenset(MODES)
    mon = EstimateMonitor(setup.scene)
    mask = np.zeros((k, n), dtype=bool)
    hull = np.zeros((k, n), dtype=bool)
    for j in range(k + 1):
        bad = mon.update(x[j, 3::2], j * record.dt)
        if j == 0:
            continue
        e = record.estimate[j - 1]
        for i in range(n):
            mask[j - 1, i] = bad[both if e is None else e[i]][i]
            hull[j - 1, i] = bad[both][i]
    alive = record.present[:k] & record.present[1 : k + 1]
    mask &= alive
    hull &= alive
    open_ = np.stack([(x[:k, 0] < z.ego[1]) & (x[:k, 2 * i + 2] < z.agent[1])
                      for i, z in enumerate(setup.zones)], axis=1)
    flagged = np.zeros(n, dtype=bool)
    last = next((e for e in reversed(record.extra) if e and "flags" in e), None)
    if last is not None:
        flagged = np.asarray(last["flags"], dtype=bool)
    return {"steps": mask.sum(axis=0), "hull_steps": hull.sum(axis=0),
            "open_steps": (mask & open_).sum(axis=0), "flagged": flagged, "mask": mask}
