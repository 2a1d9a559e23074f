"""Occupancy windows of the agents and plans of the controlled vehicle, in highway-env's own time.

The supervisor's step is the policy period ``T = n h`` (``n`` simulation substeps of ``h``
seconds). highway-env integrates every vehicle with explicit Euler, ``s_{k+1} = s_k + h v_k``,
``v_{k+1} = v_k + h a_k``, and checks collisions only at the substep instants ``t_k = k h``. This
module therefore works on those instants:

* **Agents** (Sec. VIII, design note sec. 2): an agent with path coordinate ``s``, speed ``v`` and
  an acceleration band ``[a_lo, a_hi]`` (speeds in ``[0, vmax]``) can be inside the agent interval
  ``[alo, ahi]`` of a zone only during ``[t_in, t_out]``: ``t_in`` is the time the extremal
  trajectory "``a_hi`` until ``vmax``" reaches ``alo``, ``t_out`` the time "``a_lo`` until stop"
  passes ``ahi`` (``inf`` if it stops before). The path coordinate moves at ``rho v`` with
  ``rho`` in ``[rho_lo, rho_hi]`` (lateral offset on curved lanes, heading error), so the upper
  trajectory uses ``rho_hi`` and the lower one ``rho_lo``. Euler stays inside these continuous
  envelopes at the instants: its position is a left Riemann sum of speeds bounded by the
  (monotone) extremal speeds, which is below the integral of the nondecreasing upper speed and
  above that of the nonincreasing lower speed.
* **Controlled vehicle**: its plans are simulated exactly with the environment's own low-level
  controller (:class:`MetaActionEgo`, :class:`AccelerationEgo`): the speeds at the instants are
  what highway-env computes; positions get the same ``rho`` band. A plan is "the candidate action
  for one period, then the *go* rule for ``m`` periods, then the *brake* rule for ever"
  (``m = 0 .. M``) or "..., then the *go* rule for ever" (``m = inf``). Both rules are fixed
  functions of the speed, so the family is closed under tails: the tail of plan ``(a, m)`` is
  plan ``(go, m - 1)`` (``(brake, 0)`` for ``m = 0``, ``(go, inf)`` for ``m = inf``), so if a
  plan was feasible at step ``k`` its tail is feasible at ``k + 1`` (design note sec. 3; the
  agents' new windows lie inside the old ones shifted by ``T``). That is why an admissible action
  always exists while the model holds. The plans with ``0 < m < inf`` are "commit, clear the
  junction, then stop behind whoever is ahead": without them an ego that may not stop inside a
  zone (vehicles may still appear there) could never enter behind a leader.
* **Feasible**: no instant at which the ego's position interval meets a zone's ego interval lies
  in that zone's window; past the horizon the ego is taken anywhere between its position at the
  horizon and its limit position (brake) or beyond (go).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmhs._jit import njit
from hmhs.errors import ModelError, field_error
from hmhs.kinematics import LongitudinalDynamics, advance, band_window
from hmhs.tolerances import TIME_ATOL


# cached through hmhs._jit: its cache is keyed by every kernel module's source, so a change of
# kinematics.band_window (which this kernel calls) cannot leave a stale compiled copy
@njit(cache=True)
def _windows_kernel(s, v, vmax, a_lo, a_hi, alo, ahi, rho_lo, rho_hi, eps, out_in, out_out):
    prm_hi = np.empty(5)
    prm_lo = np.empty(5)
    for i in range(s.size):
        vi = max(v[i], 0.0)
        # path-rate scaling: upper trajectory at rho_hi (speed, band, top speed), lower at rho_lo
        prm_hi[0], prm_hi[1], prm_hi[2], prm_hi[3], prm_hi[4] = 1.0, 0.0, 0.0, 0.0, rho_hi * max(vmax[i], vi)
        prm_lo[0], prm_lo[1], prm_lo[2], prm_lo[3], prm_lo[4] = 1.0, 0.0, 0.0, 0.0, rho_lo * max(vmax[i], vi)
        t_in, _ = band_window(prm_hi, s[i], rho_hi * vi, alo[i], ahi[i], rho_hi * a_lo[i], rho_hi * a_hi[i])
        # the low-speed deficit eps lasts at most until the lower trajectory stops (v / |a_lo| <=
        # vmax / |a_lo|), so it shifts the exit point by at most eps * vmax / |a_lo|: a constant,
        # so that a later window lies inside the earlier one shifted (recursive feasibility)
        if a_lo[i] < 0.0:
            shift = eps * max(vmax[i], vi) / -a_lo[i]
        else:  # a lower trajectory that never stops: no deficit, or one without bound
            shift = 0.0 if eps == 0.0 else np.inf
        _, t_out = band_window(
            prm_lo, s[i], rho_lo * vi, alo[i], ahi[i] + shift, rho_lo * a_lo[i], rho_lo * a_hi[i]
        )
        if s[i] > ahi[i]:
            t_in, t_out = np.inf, -np.inf
        out_in[i] = t_in
        out_out[i] = t_out


@njit(cache=True)
def _meta_plan_kernel(v0, first_target, ts, go_periods, periods, n, h, tau, out):
    # MetaActionEgo.plan_speeds per plan in scalar arithmetic: the same operations in the same
    # order (index by round-half-even = np.rint, the speed controller's Euler update), no arrays
    top = ts.size - 1
    for i in range(first_target.size):
        for j in range(go_periods.size):
            v = v0
            target = first_target[i]
            for p in range(periods):
                if p > 0:
                    x = (v - ts[0]) / (ts[-1] - ts[0])
                    idx = int(min(max(np.rint(x * top), 0.0), float(top)))
                    if (p - 1) < go_periods[j]:
                        target = ts[min(max(idx + 1, 0), top)]
                    else:
                        target = ts[min(max(idx - 1, 0), top)]
                for k in range(n):
                    v = v + h * (target - v) / tau
                    out[i, j, p * n + k] = v


@njit(cache=True)
def _contact_runs(hi, lo, elo, ehi, k1, k2):
    # per plan p and box b: k1 = first instant with hi >= elo (searchsorted left), k2 = last
    # instant with lo <= ehi (searchsorted right - 1); hi and lo are nondecreasing in time
    P, K = hi.shape
    for p in range(P):
        for b in range(elo.size):
            a, z = 0, K
            while a < z:
                m = (a + z) // 2
                if hi[p, m] < elo[b]:
                    a = m + 1
                else:
                    z = m
            k1[p, b] = a
            a, z = 0, K
            while a < z:
                m = (a + z) // 2
                if lo[p, m] <= ehi[b]:
                    a = m + 1
                else:
                    z = m
            k2[p, b] = a - 1


@njit(cache=True)
def _verdicts(k1, k2, w1, w2, t, lo_end, end_hi, elo, ehi, late, t_in, t_out, counts, ok, slack):
    # per plan: conflict with a zone that counts = the run of instants meeting it overlaps its
    # window, or it is still possible after the horizon; slack = the smallest gap between a
    # touched zone's occupancy [first, last] and its window (plans_feasible's docstring)
    P, B = k1.shape
    K = t.size
    for p in range(P):
        good = True
        best = np.inf
        for b in range(B):
            if not counts[p, b]:
                continue
            if max(k1[p, b], w1[b]) <= min(k2[p, b], w2[b]):
                good = False
            elif late[b] and end_hi[p] >= elo[b] and lo_end[p] <= ehi[b]:
                good = False
            if k1[p, b] <= k2[p, b]:
                first = t[min(max(k1[p, b], 0), K - 1)]
                last = t[min(max(k2[p, b], 0), K - 1)]
                gap = max(t_in[b] - last, first - t_out[b])
                if gap < best:
                    best = gap
        ok[p] = good
        slack[p] = best


def agent_windows(
    s: np.ndarray,
    v: np.ndarray,
    vmax: np.ndarray,
    a_lo: np.ndarray,
    a_hi: np.ndarray,
    alo: np.ndarray,
    ahi: np.ndarray,
    rho: tuple[float, float] = (1.0, 1.0),
    eps: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy windows ``[t_in, t_out]`` of agent intervals ``[alo, ahi]`` (module docstring).

    :func:`hmhs.kinematics.band_window` (``vmin = 0``: a vehicle that can stop before leaving has
    ``t_out = inf``) on the path-rate-scaled dynamics. The path coordinate advances at a rate in
    ``[rho_lo v - eps, rho_hi v]`` (``eps`` covers the sideways motion of highway-env's bicycle
    model at low speed, where the steering saturates). All arguments broadcast; speeds below 0
    are taken as 0 (a reversing vehicle only moves away). ``(inf, -inf)`` when past ``ahi``.

    Examples
    --------
    An agent 20 m before a zone at 10 m/s (its top speed) arrives after 2 s and, since it can brake
    at 6 m/s² to a stop within 8.3 m, may never leave:

    >>> t_in, t_out = agent_windows(0.0, 10.0, 10.0, -6.0, 6.0, 20.0, 25.0)
    >>> float(t_in[0]), float(t_out[0])
    (2.0, inf)
    """
    arrs = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(x, dtype=float)) for x in (s, v, vmax, a_lo, a_hi, alo, ahi))
    )
    flat = [np.ascontiguousarray(x).ravel() for x in arrs]
    out_in = np.empty(flat[0].size)
    out_out = np.empty(flat[0].size)
    _windows_kernel(*flat, float(rho[0]), float(rho[1]), float(eps), out_in, out_out)
    return out_in.reshape(arrs[0].shape), out_out.reshape(arrs[0].shape)


def agent_envelope(
    s: np.ndarray,
    v: np.ndarray,
    vmax: float,
    a_lo: float,
    a_hi: float,
    t: float,
    rho: tuple[float, float] = (1.0, 1.0),
    eps: float = 0.0,
) -> tuple[float, float]:
    """Lowest and highest path coordinate the agent can have after ``t`` seconds (the monitor's test)."""
    v = max(float(v), 0.0)
    top = max(float(vmax), v)
    lo_dyn = LongitudinalDynamics(vmin=0.0, vmax=rho[0] * top)
    hi_dyn = LongitudinalDynamics(vmin=0.0, vmax=rho[1] * top)
    p_lo, _ = advance(lo_dyn, float(s), rho[0] * v, rho[0] * a_lo, t)
    p_hi, _ = advance(hi_dyn, float(s), rho[1] * v, rho[1] * a_hi, t)
    return float(p_lo) - eps * t, float(p_hi)


@dataclass(frozen=True)
class MetaActionEgo:
    """highway-env's ``MDPVehicle`` under ``DiscreteMetaAction`` (longitudinal), replicated exactly.

    At the first substep of a period the meta-action sets the target speed (``FASTER``:
    ``target_speeds[round-index(v) + 1]``, ``SLOWER``: ``[... - 1]``, ``IDLE``: unchanged); every
    substep the speed controller applies ``a = (target - v) / tau`` (``tau = 1 / KP_A``). Brake
    rule = ``SLOWER`` for ever, go rule = ``FASTER`` for ever.
    """

    target_speeds: tuple[float, ...]
    tau: float
    h: float
    n: int
    actions: tuple[str, ...] = ("SLOWER", "IDLE", "FASTER")

    def __post_init__(self) -> None:
        if len(self.target_speeds) < 2 or np.any(np.diff(self.target_speeds) <= 0):
            raise field_error(
                ModelError, "target_speeds", "must be >= 2 increasing speeds", self.target_speeds
            )
        for name in ("tau", "h"):
            if not getattr(self, name) > 0:
                raise field_error(ModelError, name, "must be > 0", getattr(self, name))
        if self.n < 1:
            raise field_error(ModelError, "n", "must be >= 1", self.n)

    @property
    def period(self) -> float:
        return self.n * self.h

    def _index(self, v: np.ndarray) -> np.ndarray:
        ts = np.asarray(self.target_speeds)
        x = (v - ts[0]) / (ts[-1] - ts[0])
        return np.clip(np.round(x * (ts.size - 1)), 0, ts.size - 1).astype(int)

    def _target(self, label: str, v: np.ndarray, target: np.ndarray) -> np.ndarray:
        ts = np.asarray(self.target_speeds)
        if label == "FASTER":
            return ts[np.clip(self._index(v) + 1, 0, ts.size - 1)]
        if label == "SLOWER":
            return ts[np.clip(self._index(v) - 1, 0, ts.size - 1)]
        return target

    def _period(self, v: np.ndarray, target: np.ndarray) -> np.ndarray:
        out = np.empty(v.shape + (self.n,))
        for k in range(self.n):
            v = v + self.h * (target - v) / self.tau
            out[..., k] = v
        return out

    def speeds(
        self, v0: float, target0: float, first: tuple[str, ...], rule: str, periods: int
    ) -> np.ndarray:
        """Speeds at the instants ``h, 2h, ..., periods * T`` for each first action, then ``rule``.

        Returns shape ``(len(first), periods * n)``.
        """
        v = np.full(len(first), float(v0))
        target = np.full(len(first), float(target0))
        chunks = []
        for p in range(periods):
            if p == 0:
                target = np.array([self._target(a, v[i], target[i]) for i, a in enumerate(first)], float)
            else:
                target = self._target(rule, v, target)
            seg = self._period(v, target)
            chunks.append(seg)
            v = seg[..., -1]
        return np.concatenate(chunks, axis=-1)

    def plan_speeds(
        self, v0: float, target0: float, first: tuple[str, ...], go_periods: np.ndarray, periods: int
    ) -> np.ndarray:
        """Speeds of the plans "``first[i]``, then ``FASTER`` for ``go_periods[j]`` periods, then ``SLOWER``".

        ``go_periods`` may hold ``inf`` (``FASTER`` for ever). Returns shape
        ``(len(first), len(go_periods), periods * n)``, row ``(i, j)`` equal to
        :meth:`speeds` with the same rule sequence.
        """
        m = np.ascontiguousarray(go_periods, dtype=float)
        v, tg = np.array([float(v0)]), np.array([float(target0)])
        first_target = np.array([self._target(a, v, tg)[0] for a in first], dtype=float)
        out = np.empty((len(first), m.size, periods * self.n))
        _meta_plan_kernel(float(v0), first_target, np.asarray(self.target_speeds, dtype=float), m,
                          int(periods), int(self.n), float(self.h), float(self.tau), out)
        return out

    def tail(self, v: np.ndarray) -> np.ndarray:
        """Distance still covered after the last instant under the brake rule (upper bound).

        With the target at its lowest value ``ts[0] >= 0`` the speed decays geometrically to it;
        the remaining Euler sum is at most ``tau * v`` when ``ts[0] == 0``, ``inf`` otherwise.
        """
        return np.where(self.target_speeds[0] <= 0, self.tau * np.maximum(v, 0.0), np.inf)

    def accelerations(self, v0: float, target0: float) -> np.ndarray:
        """Mean acceleration over one period of each action: the value the agent's choice maps to."""
        # one period of each action: plan_speeds' first period (the same kernel arithmetic)
        sp = self.plan_speeds(v0, target0, self.actions, np.zeros(1), 1)[:, 0]
        return (sp[:, -1] - v0) / self.period


@dataclass(frozen=True)
class AccelerationEgo:
    """highway-env's kinematic ``Vehicle`` under ``ContinuousAction`` (longitudinal only).

    The acceleration set at the first substep is held for the whole period. The shield never asks
    for a speed below 0 (``a >= -v / T``), so the vehicle does not reverse. Brake rule:
    ``a = max(a_min, -v / T)`` (stops exactly); go rule: ``a = min(a_max, max(0, (v_go - v) / T))``.
    """

    a_min: float
    a_max: float
    v_go: float
    h: float
    n: int

    def __post_init__(self) -> None:
        if not self.a_min < 0 < self.a_max:
            raise field_error(
                ModelError, "acceleration_range", "must satisfy a_min < 0 < a_max", (self.a_min, self.a_max)
            )
        if not self.v_go > 0:
            raise field_error(ModelError, "v_go", "must be > 0", self.v_go)

    @property
    def period(self) -> float:
        return self.n * self.h

    def floor(self, v0: float) -> float:
        """Smallest acceleration that keeps the speed >= 0 over the period."""
        return max(self.a_min, -max(float(v0), 0.0) / self.period)

    def _rule(self, rule: str, v: np.ndarray) -> np.ndarray:
        T = self.period
        if rule == "brake":
            return np.maximum(self.a_min, -np.maximum(v, 0.0) / T)
        return np.minimum(self.a_max, np.maximum(0.0, (self.v_go - v) / T))

    def speeds(self, v0: float, first: np.ndarray, rule: str, periods: int) -> np.ndarray:
        """Speeds at the instants for each first acceleration, then ``rule``; ``(len(first), periods*n)``."""
        a = np.asarray(first, dtype=float)
        v = np.full(a.shape, float(v0))
        k = np.arange(1, self.n + 1)
        chunks = []
        for p in range(periods):
            if p > 0:
                a = self._rule(rule, v)
            seg = v[:, None] + self.h * a[:, None] * k[None, :]
            chunks.append(seg)
            v = seg[:, -1]
        return np.concatenate(chunks, axis=-1)

    def plan_speeds(self, v0: float, first: np.ndarray, go_periods: np.ndarray, periods: int) -> np.ndarray:
        """Speeds of "``first[i]``, then go for ``go_periods[j]`` periods (may be ``inf``), then brake".

        Shape ``(len(first), len(go_periods), periods * n)``.
        """
        a = np.asarray(first, dtype=float)
        m = np.asarray(go_periods, dtype=float)
        a = np.broadcast_to(a[:, None], (a.size, m.size)).copy()
        v = np.full(a.shape, float(v0))
        k = np.arange(1, self.n + 1)
        chunks = []
        for p in range(periods):
            if p > 0:
                a = np.where((p - 1) < m[None, :], self._rule("go", v), self._rule("brake", v))
            seg = v[..., None] + self.h * a[..., None] * k
            chunks.append(seg)
            v = seg[..., -1]
        return np.concatenate(chunks, axis=-1)

    def tail(self, v: np.ndarray) -> np.ndarray:
        """Distance still covered after the horizon under the brake rule (upper bound).

        The speed is nonincreasing and reaches 0 within ``floor(v / (|a_min| T)) + 1`` periods, so
        the Euler sum is at most ``v`` times that time.
        """
        v = np.maximum(v, 0.0)
        T = self.period
        return v * (np.floor(v / (-self.a_min * T)) + 1.0) * T


def plan_positions(
    v0: float, speeds: np.ndarray, s0: float, h: float, rho: tuple[float, float], eps: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest ego path coordinate at the instants ``h .. K h`` (Euler sums of ``v0, v_1, ...``).

    Each substep advances the coordinate by ``h`` times a rate in ``[rho_lo v - eps, rho_hi v]``.
    """
    P = speeds.shape[0]
    v = np.maximum(np.concatenate([np.full((P, 1), float(v0)), speeds[:, :-1]], axis=1), 0.0)
    lo = s0 + h * np.cumsum(rho[0] * v - eps, axis=1)
    return np.maximum.accumulate(lo, axis=1), s0 + h * np.cumsum(rho[1] * v, axis=1)


def plans_feasible(
    v0: float,
    speeds: np.ndarray,
    s0: float,
    h: float,
    boxes: np.ndarray,
    t_in: np.ndarray,
    t_out: np.ndarray,
    rho: tuple[float, float],
    tail: np.ndarray | None,
    eps: float = 0.0,
    owner: np.ndarray | None = None,
    after_horizon: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Which plans avoid every zone during its window (module docstring).

    Parameters
    ----------
    v0 : float
        The ego's speed now.
    speeds : ndarray, shape (P, K)
        The ego's speeds at the instants ``h .. K h`` for ``P`` plans.
    s0 : float
        The ego's path coordinate now.
    h : float
        Substep [s].
    boxes : ndarray, shape (B, 5)
        Zones ``(elo, ehi, alo, ahi, shared)`` (:func:`.geometry.conflict_boxes`); ``t_in``,
        ``t_out``: their windows, shape ``(B,)``.
    rho : (float, float)
        Path-rate band of the ego.
    tail : ndarray, shape (P,), or None
        Distance still possible after the horizon (brake plans); ``None`` or ``inf``: unbounded (go plans).
    eps : float
        Low-speed progress deficit of the ego [m/s].
    owner : ndarray of int, shape (B,), optional
        Agent of each zone. A *shared* zone (car following on a common lane after a merge)
        counts only for plans that do not pass every merge zone of its agent before that
        agent's window: if the ego merges first the agent is behind it on the common lane, a
        follower (module docstring of :mod:`.shield`).
    after_horizon : bool
        Whether a zone whose window lasts beyond the last instant conflicts with the plan's
        positions after it (default). ``False`` checks the instants only (the one-step ablation of
        :class:`.settings.ShieldSettings`, not sound).

    Returns
    -------
    ok : ndarray of bool, shape (P,)
        Whether each plan is feasible.
    slack : ndarray, shape (P,)
        Seconds between the plan's occupancy of a zone and that zone's window, smallest over the
        zones that count and that the plan enters before the horizon (``inf`` if none): the
        safety margin.
    """
    P, K = speeds.shape
    B = boxes.shape[0]
    if B == 0:
        return np.ones(P, dtype=bool), np.full(P, np.inf)
    lo, hi = plan_positions(v0, speeds, s0, h, rho, eps)
    t = h * np.arange(1, K + 1)
    # Time comparisons on the unsafe side of the tolerance policy: an instant within TIME_ATOL of
    # a window counts as inside it.
    # lo and hi are nondecreasing in time, so the instants at which a plan meets a box form one
    # run [k1, k2] (k1: first hi >= elo, k2: last lo <= ehi), and those inside a window one run
    # [w1, w2]: the same comparisons as testing every instant, found by bisection
    k1 = np.empty((P, B), dtype=np.int64)
    k2 = np.empty((P, B), dtype=np.int64)
    _contact_runs(np.ascontiguousarray(hi), np.ascontiguousarray(lo), np.ascontiguousarray(boxes[:, 0]),
                  np.ascontiguousarray(boxes[:, 1]), k1, k2)
    w1 = np.searchsorted(t, t_in - TIME_ATOL, side="left")
    w2 = np.searchsorted(t, t_out + TIME_ATOL, side="right") - 1
    touched = k1 <= k2  # (P, B)
    # after the horizon: the ego lies in [lo_K, hi_K + tail] (or [lo_K, inf))
    late = t_out > t[-1] + TIME_ATOL if after_horizon else np.zeros(B, dtype=bool)
    end_hi = hi[:, -1] + (np.inf if tail is None else rho[1] * tail)
    counts = np.ones((P, B), dtype=bool)
    shared = boxes[:, 4] > 0.5
    if owner is not None and shared.any():
        last = np.where(touched, t[np.clip(k2, 0, K - 1)], t[-1])
        # passed: the plan leaves the merge zone before the agent's window opens; a zone the ego is
        # in now but at no later instant is left within the first substep (t = 0 < t_in)
        now_in = (s0 >= boxes[None, :, 0]) & (t_in[None, :] > TIME_ATOL)
        gone = ~touched & ((s0 > boxes[None, :, 1]) | now_in)
        passed = np.isfinite(t_in)[None, :] & ((touched & (last < t_in[None, :] - TIME_ATOL)) | gone)
        for g in np.unique(owner[shared]):
            merge = (owner == g) & ~shared
            before = passed[:, merge].all(axis=1) if merge.any() else np.zeros(P, dtype=bool)
            counts[:, (owner == g) & shared] = ~before[:, None]
    ok = np.empty(P, dtype=np.bool_)
    slack = np.empty(P)
    _verdicts(k1, k2, w1, w2, t, np.ascontiguousarray(lo[:, -1]), np.ascontiguousarray(end_hi, dtype=float),
              np.ascontiguousarray(boxes[:, 0]),
              np.ascontiguousarray(boxes[:, 1]), late, np.ascontiguousarray(t_in, dtype=float),
              np.ascontiguousarray(t_out, dtype=float), counts, ok, slack)
    return ok, slack
