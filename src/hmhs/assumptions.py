"""Equivalence of Problems 1 and 2 (Sec. VII): Assumptions 1 and 2 and the premises of Thm. 5.

Thm. 5: under Assumption 1 (``Pre(q̄, Bad) ⊆ ∪_{q∈q̄} Pre(q, Bad)`` for every estimator mode
``q̄``) and Assumption 2 (every mode weakly distinguishable, Def. 23), the capture sets of the
estimator equal those of the HMHS (``C_q = Ĉ_q``); without them only weak equivalence holds
(Prop. 4: ``Ĉ ⊇ C``, estimator-based safe feedbacks are safe for H).

The checks here are the paper's sufficient conditions, evaluated on the model:

- Assumption 1, Prop. 19 (i) (with Prop. 18): in a two-agent game (Def. 22), for each mode the
  set ``{f²(x, q, u, d) : d ∈ D}`` is a box ``[L_k, U_k]`` and the union over ``q ∈ q̄`` is a box.
- Assumption 1, Prop. 19 (ii) (with Prop. 17): ``f²`` is an order-preserving family
  ``f(x², θ)`` with ``θ`` in per-mode intervals whose union is connected, and ``Bad`` constrains
  only the first coordinate of agent 2.
- Assumption 1 refuted: a grid node in an exact ``Pre(q̄, Bad)`` that lies in no exact
  ``Pre(q, Bad)`` (a witness, as in Example 3).
- Assumption 2: the chain-of-integrators test ``|β_i − β_j| > d̄`` (Sec. VII-A), Prop. 20's
  column-span test for linear modes (ranks), and Def. 23 directly when every mode's velocity set
  is an axis-aligned box.

Model properties that are not algebraic (box-shaped velocity sets, order preservation, the
two-agent structure) are checked on sample states (``points``): the verdict says so and names
the sample count; a failure on a sample is a counterexample, success is evidence on the samples.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmhs.errors import ModelError, field_error
from hmhs.sets import Box, BoxUnion, Grid, Set
from hmhs.tolerances import REL_TOL

__all__ = [
    "EquivalenceReport",
    "OrderFamily",
    "Verdict",
    "assumption1",
    "box_images",
    "chain_of_integrators",
    "check_equivalence",
    "def23_boxes",
    "linear_terms",
    "prop19_box",
    "prop19_order",
    "prop20",
]


@dataclass(frozen=True)
class Verdict:
    """Outcome of one check: ``holds`` is True (established), False (refuted) or None (open)."""

    name: str
    holds: bool | None
    reason: str
    witness: Any = None

    def __str__(self) -> str:
        tag = {True: "holds", False: "FAILS", None: "not established"}[self.holds]
        return f"{self.name}: {tag} ({self.reason})"


def _label(modes: Iterable[str]) -> str:
    return "{" + ",".join(sorted(modes)) + "}"


# ----------------------------------------------------------------------------------------------
# velocity sets of the uncontrolled agent
# ----------------------------------------------------------------------------------------------


def _disturbance_samples(box: Box, per_axis: int = 5) -> np.ndarray:
    axes = [
        np.linspace(lo, hi, per_axis) if hi > lo else np.array([lo])
        for lo, hi in zip(box.lower, box.upper, strict=True)
    ]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, box.dim)


def box_images(
    system: Any, mode: str, points: np.ndarray, controls: np.ndarray, axes: Sequence[int] | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """Boxes ``{f(x, mode, u, d) : d ∈ D}`` restricted to ``axes``, or None if not boxes.

    The image of the box ``D`` is an axis-aligned box when every coordinate of ``f`` depends on
    at most one disturbance coordinate and every disturbance coordinate moves at most one
    coordinate of ``f`` (then, ``f`` continuous in ``d``, the image is the product of the
    coordinate ranges). Checked on a 5-point-per-axis sample of ``D`` at every ``(x, u)``.
    Returns ``(lower, upper)`` of shape ``(len(points), len(controls), len(axes))``.
    """
    box = system.disturbance_for(mode)
    ax = list(range(system.state_dim)) if axes is None else list(axes)
    ds = _disturbance_samples(box)
    x = points[:, None, None, :]
    u = controls[None, :, None, :]
    f = np.asarray(
        system.vector_field(
            mode,
            np.broadcast_to(x, (len(points), len(controls), len(ds), system.state_dim)),
            np.broadcast_to(u, (len(points), len(controls), len(ds), u.shape[-1])),
            np.broadcast_to(ds[None, None], (len(points), len(controls), len(ds), box.dim)),
        )
    )
    f = f[..., ax]
    # which disturbance coordinates move which state coordinates (sample differences)
    dep = np.zeros((len(ax), box.dim), dtype=bool)
    for j in range(box.dim):
        others = [a for a in range(box.dim) if a != j]
        for key in {tuple(r) for r in np.round(ds[:, others], 12)} if others else {()}:
            sel = np.all(np.isclose(ds[:, others], key), axis=1) if others else np.ones(len(ds), bool)
            vals = f[:, :, sel, :]
            dep[:, j] |= np.any(np.ptp(vals, axis=2) > REL_TOL * (1 + np.abs(vals).max()), axis=(0, 1))
    if np.any(dep.sum(axis=1) > 1) or np.any(dep.sum(axis=0) > 1):
        return None
    return f.min(axis=2), f.max(axis=2)


def prop19_box(
    system: Any, modes: Iterable[str], agent2_axes: Sequence[int], points: np.ndarray, controls: np.ndarray
) -> Verdict:
    """Prop. 19 (i) / Prop. 18 for ``q̄ = modes`` on sample states: boxes whose union is a box."""
    modes = sorted(modes)
    name = f"Prop. 19 (i) for {_label(modes)}"
    images = {}
    for q in modes:
        img = box_images(system, q, points, controls, agent2_axes)
        if img is None:
            return Verdict(name, None, f"the velocity set of mode {q!r} is not an axis-aligned box")
        images[q] = img
    n = len(points) * len(controls)
    for i in range(len(points)):
        for k in range(len(controls)):
            boxes = [Box(images[q][0][i, k], images[q][1][i, k]) for q in modes]
            lo = np.min([b.lower for b in boxes], axis=0)
            hi = np.max([b.upper for b in boxes], axis=0)
            union = BoxUnion(boxes, len(agent2_axes))
            ok, pt = Box(lo, hi).is_subset(union, witness=True)
            if not ok:
                return Verdict(
                    name,
                    None,
                    "the union of the per-mode boxes is not a box at state "
                    f"{points[i].tolist()} (gap at {np.asarray(pt).tolist()})",
                    points[i],
                )
    return Verdict(name, True, f"per-mode velocity boxes, union a box, on {n} sampled (x, u)")


@dataclass(frozen=True)
class OrderFamily:
    """Prop. 17's family: ``f²(x², q, d) = field(x², θ)``, ``θ ∈ theta[q]`` (scalar θ).

    Parameters
    ----------
    field : callable
        ``field(x2 (..., n2), theta (...)) -> ẋ2``, cooperative in ``x2`` and nondecreasing in
        ``θ`` (order preserving flow, Prop. 17 (i)).
    theta : mapping mode -> (lo, hi)
        The per-mode intervals ``[θ_L^k, θ_U^k]``.
    """

    field: Callable[[np.ndarray, np.ndarray], np.ndarray]
    theta: Mapping[str, tuple[float, float]]


def prop19_order(
    system: Any, modes: Iterable[str], agent2_axes: Sequence[int], family: OrderFamily, points: np.ndarray
) -> Verdict:
    """Prop. 19 (ii) / Prop. 17 for ``q̄ = modes``: connected θ-union, order preservation, B2."""
    modes = sorted(modes)
    name = f"Prop. 19 (ii) for {_label(modes)}"
    missing = [q for q in modes if q not in family.theta]
    if missing:
        return Verdict(name, None, f"no θ interval for modes {missing}")
    ivs = sorted((float(family.theta[q][0]), float(family.theta[q][1])) for q in modes)
    reach = ivs[0][1]
    for lo, hi in ivs[1:]:
        if lo > reach:
            return Verdict(name, None, f"θ intervals {ivs} are not connected (gap ({reach}, {lo}))")
        reach = max(reach, hi)
    x2 = points[:, list(agent2_axes)]
    n2 = len(agent2_axes)
    # the family reproduces the model: velocity range of each mode = field at the θ endpoints
    dummy_u = np.zeros((len(points), system.control_dim))
    for q in modes:
        lo_t, hi_t = family.theta[q]
        ds = _disturbance_samples(system.disturbance_for(q))
        fq = np.stack(
            [
                np.asarray(
                    system.vector_field(q, points, dummy_u, np.broadcast_to(d, (len(points), len(d))))
                )[:, list(agent2_axes)]
                for d in ds
            ]
        )
        th = np.linspace(lo_t, hi_t, 9)
        ff = np.stack([np.asarray(family.field(x2, np.full(len(points), t))) for t in th])
        if not (np.allclose(fq.min(axis=0), ff.min(axis=0)) and np.allclose(fq.max(axis=0), ff.max(axis=0))):
            return Verdict(name, None, f"OrderFamily does not reproduce the velocity range of mode {q!r}")
    # order preservation: nondecreasing in θ and cooperative in x2 (probed)
    thetas = np.linspace(ivs[0][0], reach, 7)
    vals = np.stack([np.asarray(family.field(x2, np.full(len(points), t))) for t in thetas])
    if np.any(np.diff(vals, axis=0) < -REL_TOL):
        return Verdict(name, None, "field is not nondecreasing in θ")
    for j in range(n2):
        y = x2.copy()
        y[:, j] += 1e-6 * (1 + np.abs(y[:, j]))
        for t in thetas:
            df = np.asarray(family.field(y, np.full(len(points), t))) - np.asarray(
                family.field(x2, np.full(len(points), t))
            )
            df[:, j] = 0
            if np.any(df < -1e-9):
                return Verdict(name, None, f"field is not cooperative (d f_i / d x2_{j + 1} < 0)")
    bad = system.unsafe
    if isinstance(bad, Box):
        rest = [a for a in agent2_axes[1:]]
        if not all(np.isneginf(bad.lower[a]) and np.isposinf(bad.upper[a]) for a in rest):
            return Verdict(name, None, "Bad constrains more than the first coordinate of agent 2")
    else:
        return Verdict(name, None, "Bad is not a box B1 × B2")
    return Verdict(
        name, True, f"θ-union {ivs[0][0]}..{reach} connected, order preserving on {len(points)} samples"
    )


def assumption1(
    system: Any,
    modes: Iterable[str],
    *,
    agent2_axes: Sequence[int] | None = None,
    family: OrderFamily | None = None,
    points: np.ndarray | None = None,
    controls: np.ndarray | None = None,
    exact_pre: Callable[[frozenset[str]], Set] | None = None,
    grid: Grid | None = None,
) -> Verdict:
    """Assumption 1 for the estimate ``modes``: refuted by a witness, or Prop. 19 (i)/(ii)."""
    key = frozenset(modes)
    name = f"Assumption 1 for {_label(key)}"
    if len(key) == 1:
        return Verdict(name, True, "a single mode: Pre(q̄, Bad) = Pre(q, Bad)")
    if exact_pre is not None and grid is not None:
        nodes = grid.nodes().reshape(-1, grid.dim)
        big = np.asarray(exact_pre(key).contains(nodes))
        small = np.zeros(len(nodes), dtype=bool)
        for q in key:
            small |= np.asarray(exact_pre(frozenset({q})).contains(nodes))
        extra = np.flatnonzero(big & ~small)
        if extra.size:
            w = nodes[extra[0]]
            return Verdict(
                name,
                False,
                f"{extra.size} grid nodes of Pre(q̄, Bad) lie in no Pre(q, Bad), e.g. x = {w.tolist()}",
                w,
            )
    reasons = []
    if agent2_axes is not None and points is not None:
        ctl = (
            controls
            if controls is not None
            else np.asarray([system.control_set.lower, system.control_set.upper])
        )
        v = prop19_box(system, key, agent2_axes, points, ctl)
        if v.holds:
            return Verdict(name, True, f"by {v.name}: {v.reason}")
        reasons.append(v.reason)
        if family is not None:
            v = prop19_order(system, key, agent2_axes, family, points)
            if v.holds:
                return Verdict(name, True, f"by {v.name}: {v.reason}")
            reasons.append(v.reason)
    else:
        reasons.append("no two-agent structure given (agent2_axes, points)")
    if exact_pre is not None and grid is not None:
        reasons.append("no witness on the grid")
    return Verdict(name, None, "; ".join(reasons))


# ----------------------------------------------------------------------------------------------
# Assumption 2
# ----------------------------------------------------------------------------------------------


def chain_of_integrators(betas: Mapping[str, float], d_bar: float) -> dict[str, Verdict]:
    """Sec. VII-A: ``f = (x2, …, xn, β_i + u + d)``, ``|d| <= d̄``; q_i is weakly
    distinguishable if ``|β_i − β_j| > d̄`` for every ``j ≠ i`` (sufficient)."""
    if not (np.isfinite(d_bar) and d_bar >= 0):
        raise field_error(ModelError, "d_bar", "must be a finite float >= 0", d_bar)
    out = {}
    for qi, bi in betas.items():
        close = [qj for qj, bj in betas.items() if qj != qi and not abs(bi - bj) > d_bar]
        name = f"Assumption 2 (chain test) for {qi!r}"
        if close:
            out[qi] = Verdict(name, None, f"|β_{qi} − β_j| <= d̄ = {d_bar} for j in {close}")
        else:
            out[qi] = Verdict(name, True, f"|β_{qi} − β_j| > d̄ = {d_bar} for all j")
    return out


def _rank(m: np.ndarray) -> int:
    if m.size == 0:
        return 0
    s = np.linalg.svd(m, compute_uv=False)
    if s.size == 0 or s[0] == 0:
        return 0
    return int(np.sum(s > REL_TOL * max(m.shape) * max(1.0, s[0]) * 1e3))


def prop20(
    A: Mapping[str, np.ndarray],
    B: Mapping[str, np.ndarray],
    M: Mapping[str, np.ndarray],
    c: Mapping[str, np.ndarray] | None = None,
) -> dict[str, Verdict]:
    """Prop. 20 for linear modes ``f = A_i x + B_i u + M_i d (+ c_i)``.

    Mode ``i`` is weakly distinguishable if ``ColSpan{M_i} ∩ ColSpan{A_i − A_j | B_i − B_j | M_j}``
    ``= {0}`` for all ``j ≠ i`` (with constants, ``c_i − c_j`` joins the second span: still
    sufficient). ``dim(span X ∩ span Y) = rank X + rank Y − rank [X Y]`` with the tolerance
    ``REL_TOL``-based SVD rank. ``M_i = 0`` makes the test vacuous (the proof needs
    ``M_i d ≠ 0``): reported as not established.
    """
    out = {}
    modes = list(A)
    for i in modes:
        name = f"Assumption 2 (Prop. 20) for {i!r}"
        mi = np.atleast_2d(np.asarray(M[i], dtype=float))
        if _rank(mi) == 0:
            out[i] = Verdict(name, None, "M_i = 0: the column-span test is vacuous (needs M_i d ≠ 0)")
            continue
        bad = []
        for j in modes:
            if j == i:
                continue
            cols = [
                np.asarray(A[i], float) - np.asarray(A[j], float),
                np.atleast_2d(np.asarray(B[i], float) - np.asarray(B[j], float)),
                np.atleast_2d(np.asarray(M[j], float)),
            ]
            if c is not None:
                cols.append((np.asarray(c[i], float) - np.asarray(c[j], float)).reshape(-1, 1))
            y = np.hstack([col.reshape(mi.shape[0], -1) for col in cols])
            inter = _rank(mi) + _rank(y) - _rank(np.hstack([mi, y]))
            if inter > 0:
                bad.append((j, inter))
        if bad:
            out[i] = Verdict(
                name,
                None,
                "ColSpan{M_i} meets ColSpan{A_i−A_j|B_i−B_j|M_j} in dimension "
                + ", ".join(f"{d} for j={j!r}" for j, d in bad),
            )
        else:
            out[i] = Verdict(name, True, "ColSpan{M_i} ∩ ColSpan{A_i−A_j|B_i−B_j|M_j} = {0} for all j")
    return out


def linear_terms(system: Any, mode: str, points: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """``(A, B, M, c)`` with ``f(x, mode, u, d) = A x + B u + M d + c``, or None if not affine.

    Identified by unit perturbations at the origin and verified on ``points`` with random
    inputs from ``U`` and ``D`` (fixed seed).
    """
    n, m, p = system.state_dim, system.control_dim, system.disturbance_dim
    f = lambda x, u, d: np.asarray(system.vector_field(mode, x, u, d), dtype=float)  # noqa: E731
    z = (np.zeros(n), np.zeros(m), np.zeros(p))
    c = f(*z)
    A = np.stack([f(np.eye(n)[k], z[1], z[2]) - c for k in range(n)], axis=1)
    B = np.stack([f(z[0], np.eye(m)[k], z[2]) - c for k in range(m)], axis=1)
    M = np.stack([f(z[0], z[1], np.eye(p)[k]) - c for k in range(p)], axis=1)
    rng = np.random.default_rng(7)
    U, D = system.control_set, system.disturbance_for(mode)
    u = U.lower + rng.random((len(points), m)) * (U.upper - U.lower)
    d = D.lower + rng.random((len(points), p)) * (D.upper - D.lower)
    pred = points @ A.T + u @ B.T + d @ M.T + c
    if not np.allclose(f(points, u, d), pred, rtol=1e-9, atol=1e-9):
        return None
    return A, B, M, c


def def23_boxes(
    system: Any, points: np.ndarray, controls: np.ndarray, axes: Sequence[int] | None = None
) -> dict[str, Verdict]:
    """Def. 23 directly, for modes whose velocity sets are axis-aligned boxes (on samples).

    ``I_{q_i} = {q : f(x, q_i, u, D) ⊆ f(x, q, u, D)}`` on every sample (condition (i));
    condition (ii): on every sample some ``d`` gives ``f(x, q_i, u, d)`` outside every
    ``f(x, q, u, D)``, ``q ∉ I_{q_i}`` (exact box-union inclusion, ``hmhs.sets``).
    """
    modes = list(system.modes)
    imgs = {q: box_images(system, q, points, controls, axes) for q in modes}
    out = {}
    for qi in modes:
        name = f"Assumption 2 (Def. 23) for {qi!r}"
        if imgs[qi] is None:
            out[qi] = Verdict(name, None, "its velocity set is not an axis-aligned box")
            continue
        others = [q for q in modes if q != qi and imgs[q] is not None]
        lo_i, hi_i = imgs[qi]
        indist = [qi] + [q for q in others if np.all(imgs[q][0] <= lo_i) and np.all(imgs[q][1] >= hi_i)]
        rest = [q for q in others if q not in indist]
        fail = None
        for i, k in itertools.product(range(len(points)), range(len(controls))):
            if not rest:
                break
            bi = Box(lo_i[i, k], hi_i[i, k])
            cover = BoxUnion([Box(imgs[q][0][i, k], imgs[q][1][i, k]) for q in rest], bi.dim)
            if bi.is_subset(cover):
                fail = points[i]
                break
        if fail is not None:
            out[qi] = Verdict(
                name, False, f"at x = {fail.tolist()} every velocity of {qi!r} is one of modes {rest}", fail
            )
        else:
            out[qi] = Verdict(
                name,
                True,
                f"indistinguishable set I = {sorted(indist)}; some d leaves the "
                f"others' velocity sets on {len(points) * len(controls)} sampled (x, u)",
            )
    return out


# ----------------------------------------------------------------------------------------------
# Thm. 5
# ----------------------------------------------------------------------------------------------


@dataclass
class EquivalenceReport:
    """Which premises of Thm. 5 hold, and why (``str(report)`` prints it)."""

    assumption1: dict[frozenset[str], Verdict]
    assumption2: dict[str, Verdict]
    notes: list[str] = field(default_factory=list)

    @property
    def assumption1_holds(self) -> bool | None:
        return _all(v.holds for v in self.assumption1.values())

    @property
    def assumption2_holds(self) -> bool | None:
        return _all(v.holds for v in self.assumption2.values())

    @property
    def theorem5(self) -> Verdict:
        a1, a2 = self.assumption1_holds, self.assumption2_holds
        if a1 and a2:
            return Verdict(
                "Thm. 5", True, "Assumptions 1 and 2 hold: C_q = Ĉ_q (Problems 1 and 2 equivalent)"
            )
        why = [
            f"Assumption {k} {'fails' if v is False else 'not established'}"
            for k, v in ((1, a1), (2, a2))
            if not v
        ]
        return Verdict("Thm. 5", None, "; ".join(why) + "; only weak equivalence Ĉ ⊇ C (Prop. 4)")

    def __str__(self) -> str:
        lines = [str(v) for v in self.assumption1.values()] + [str(v) for v in self.assumption2.values()]
        lines.append(str(self.theorem5))
        lines += self.notes
        return "\n".join(lines)


def _all(values: Iterable[bool | None]) -> bool | None:
    vals = list(values)
    if any(v is False for v in vals):
        return False
    if all(v is True for v in vals):
        return True
    return None


def check_equivalence(
    system: Any,
    estimator: Any,
    *,
    points: np.ndarray | None = None,
    controls: np.ndarray | None = None,
    agent2_axes: Sequence[int] | None = None,
    family: OrderFamily | None = None,
    betas: Mapping[str, float] | None = None,
    d_bar: float | None = None,
    exact_pre: Callable[[frozenset[str]], Set] | None = None,
    grid: Grid | None = None,
) -> EquivalenceReport:
    """Report which premises of Thm. 5 hold for ``system`` with ``estimator``, and why not.

    Assumption 1 is checked for every estimator mode ``q̂`` (as ``Reach(q̂)``'s modes set, the
    one Lemma 1 uses): refuted by a grid witness when ``exact_pre`` and ``grid`` are given, else
    established by Prop. 19 (i) or (ii) on ``points``. Assumption 2 per mode: chain test
    (``betas``, ``d_bar``), else Prop. 20 when every mode is linear, else Def. 23 on box velocity
    sets (``points``); the first that establishes it is reported.
    """
    ctl = (
        controls if controls is not None else np.asarray([system.control_set.lower, system.control_set.upper])
    )
    a1 = {}
    for qhat in estimator.modes:
        key = frozenset(system.reach(qhat))
        a1[frozenset(qhat)] = assumption1(
            system,
            key,
            agent2_axes=agent2_axes,
            family=family,
            points=points,
            controls=ctl,
            exact_pre=exact_pre,
            grid=grid,
        )
    a2: dict[str, Verdict] = {}
    tried: dict[str, list[str]] = {q: [] for q in system.modes}
    if betas is not None and d_bar is not None:
        for q, v in chain_of_integrators(betas, d_bar).items():
            if v.holds:
                a2[q] = v
            else:
                tried[q].append(v.reason)
    if points is not None:
        lin = {q: linear_terms(system, q, points) for q in system.modes}
        if all(t is not None for t in lin.values()):
            res = prop20(
                {q: t[0] for q, t in lin.items()},
                {q: t[1] for q, t in lin.items()},
                {q: t[2] for q, t in lin.items()},
                {q: t[3] for q, t in lin.items()},
            )
            for q, v in res.items():
                if q not in a2 and v.holds:
                    a2[q] = v
                elif q not in a2:
                    tried[q].append(v.reason)
        res = def23_boxes(system, points, ctl)
        for q, v in res.items():
            if q not in a2 and v.holds is not None:
                a2[q] = v
            elif q not in a2:
                tried[q].append(v.reason)
    for q in system.modes:
        if q not in a2:
            a2[q] = Verdict(f"Assumption 2 for {q!r}", None, "; ".join(tried[q]) or "no test applicable")
    return EquivalenceReport(a1, a2)
