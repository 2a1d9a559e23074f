"""Sound grid predecessor operator for any low-dimensional HMHS (Def. 17, Alg. 1, Lemma 1).

``Pre(q̂, S)`` for a system whose estimate ``q̂`` gives the differential inclusion
``ẋ ∈ f̂(x, q̂, u, D) = ∪_{q ∈ q̂} f(x, q, u, D)`` (Def. 10 (iii): inside ``q̂`` the mode switches
arbitrarily), computed on a regular :class:`~hmhs.sets.Grid` as a :class:`~hmhs.sets.GridSet`.

Method (a discrete-time min-max game on grid cells, solved to its fixed point)
-----------------------------------------------------------------------------
Cell ``c`` of node ``x_c`` is the closed box ``x_c ± h/2`` (``h`` = grid spacing); the cells
tile the *cover* ``[lower − h/2, upper + h/2]``. A cell is *safe* when the controller has, for
every point of the cell, a control sample ``u`` held for one step ``dt`` such that, against
every disturbance signal and every mode signal inside ``q̂``,

1. the trajectory over ``[0, dt]`` avoids ``S`` (the *tube* test), and
2. the state at ``dt`` lies in the union of safe cells (the *successor* test),

or ends in a region the user declared safe (``safe_states``). The captured cells
are the least fixed point of the complementary operator, started from the cells that touch
``S`` (outward rounding) and computed by in-place (Gauss-Seidel) sweeps until nothing changes.

Soundness: the true capture set is inside the computed one
-----------------------------------------------------------
By induction on the sweeps, every point of a safe cell is truly safe: the sampled
zero-order-hold feedback that picks the certified ``u`` keeps the continuous-time state out of
``S`` for ever, for every measurable disturbance and mode signal. Hence the true
``Pre(q̂, S)`` (any feedback, continuous time) is contained in the union of captured cells, and
in particular every grid node of the true set is marked. What makes this hold:

- Restricting the controller (finite control samples, zero-order hold over ``dt``) can only
  enlarge the computed capture set.
- The adversary is *not* restricted: tubes and successors are over-approximated for ALL
  measurable disturbance/mode signals, by one of two enclosures (``enclosure``):

  ``"lipschitz"`` (generic). With ``V`` the vector-field values at the node for every mode in
  ``q̂`` and every vertex of ``D`` (exact extremes when ``f`` is affine in ``d``; checked), a
  Lipschitz matrix ``L`` (``|f_i(y) − f_i(x)| <= Σ_j L_ij |y_j − x_j|``) and the a-priori tube
  radius ``R = (I − dt L)^{-1} (r0 + dt max|V|)``, every velocity along the step lies in
  ``conv(V) ⊕ [−LR, LR]``; so ``x(t) ∈ x_c ± r0 + t (conv(V) ⊕ [−LR, LR])``
  (the mean of the velocity lies in that closed convex set). ``conv(V)`` is covered by
  ``mixture_resolution``-lattice boxes (the adversary may choose any of them: a union, not a
  hull), which keeps diagonal velocity sets (Example 3) tight.

  ``"monotone"`` (order-preserving systems, Prop. 15/17). If every ``f(·, q, u, d)`` is
  cooperative (``∂f_i/∂x_j >= 0``, ``i ≠ j``; checked by probing) and monotone in ``d``, the
  Kamke comparison theorem bounds every solution of the inclusion from a cell by the solutions
  of ``ẋ = min_w f(x, w)`` from the lower corner and ``ẋ = max_w f(x, w)`` from the upper corner
  (componentwise min/max over modes and vertices of ``D``). These are exact box hulls for any
  ``dt``, so long steps (few re-griddings) stay tight. Integrated with RK4; between integration
  nodes the excursion is bounded by the tent bound with derivative samples at the nodes.

- The within-step excursion (hitting ``S`` between samples) is covered by the tube test over
  ``substeps`` boxes per step; a Box target is intersected exactly, a grid target by cells.
- Outward rounding: a successor box is safe only if every cell it meets (interior overlap; a
  box that only touches a face is covered by the cell on its side) is safe; target cells are
  those whose closed box meets ``S``.
- Bounded domain: a successor leaving the cover is captured, unless it lies inside a box of
  ``safe_states`` (the user asserts those states are safe for ever, e.g. past the conflict zone
  with positive speeds, or at rest); a tube is tested against a Box target exactly, also
  beyond the grid. ``state_bounds`` (an invariant box,
  e.g. the speed saturation) clips enclosures to where states can be.

What is over-approximated: the adversary gains the cell width at every step (re-gridding), the
box hull of each enclosure piece, and the Lipschitz/excursion bounds; the controller loses its
freedom between samples and between control samples. All of it enlarges the capture set.

Not covered by a proof: the RK4 error of the monotone enclosure (``tolerance="auto"`` inflates
by twice a step-doubling estimate, per control sample and axis), floating-point rounding (give a
numeric ``tolerance``), and the Lipschitz matrix when it is estimated from grid differences
(``lipschitz=None``; exact for piecewise-affine ``f`` whose kinks are on nodes).
A node-level refinement (:meth:`GridPre.node_level`) re-does the last
step from the node point instead of the whole cell: sound on nodes (only), and tighter.

Performance: enclosures are NumPy-vectorised per *block* of decoupled coordinates
(``blocks``: the intersection's two vehicles give two 2-D blocks, so the 4-D enclosures cost two
2-D ones); the sweeps are numba kernels (``@njit(cache=True)``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from hmhs.errors import ConfigError, ModelError, SetError, field_error
from hmhs.sets import Box, BoxUnion, Grid, GridSet, IntersectionSet, Set, UnionSet

__all__ = [
    "GridCapture",
    "GridEdgeWarning",
    "GridPre",
    "GridPreSettings",
    "grid_pre",
    "grid_pre_operator",
    "target_cells",
]

class GridEdgeWarning(UserWarning):
    """A grid capture set fills the grid, or touches a grid face that is not a state bound."""


_SAFE_EXIT = 1  # block piece entirely beyond a safe exit face: the state is safe for ever
_UNSAFE_EXIT = 2  # block piece (partly) beyond a face not declared safe: captured
_ENCLOSURES = ("auto", "lipschitz", "monotone")


# ----------------------------------------------------------------------------------------------
# settings
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridPreSettings:
    """Settings of the grid predecessor operator (one frozen value, hj_reachability style).

    Parameters
    ----------
    grid : Grid
        The regular grid of nodes; cells are ``node ± spacing/2``.
    dt : float
        Step of the discrete-time game (zero-order hold of the control), > 0.
    control_samples : int or sequence of int
        Samples per control axis, evenly spaced over ``U`` including its bounds (>= 1; 1 takes
        the midpoint). More samples: a larger controller choice (smaller capture set).
    substeps : int
        Tube boxes per step for the test "the trajectory hits S between samples" (>= 1).
    integration_steps : int
        RK4 steps per substep of the monotone enclosure (>= 1).
    enclosure : {"auto", "lipschitz", "monotone"}
        How the one-step reachable set of a cell is over-approximated (module docstring).
        ``"auto"`` (default): ``"lipschitz"`` when ``lipschitz`` or ``mixture_resolution > 1`` is
        given, else ``"monotone"`` when ``f`` passes the cooperativity probe (it needs no
        Lipschitz constant, so saturations written with ``np.where`` are fine), else
        ``"lipschitz"``; the operator's ``settings.enclosure`` says which.
    lipschitz : array (n, n), optional
        Nonnegative Lipschitz matrix of ``f`` in ``x`` (``enclosure="lipschitz"``); ``None``
        estimates it from differences between neighbouring nodes.
    mixture_resolution : int
        Lattice resolution ``k`` of the cover of ``conv(V)`` by boxes (lipschitz; 1 = the box
        hull of ``V``). ``k > 1`` requires ``f`` affine in ``d`` (checked).
    blocks : tuple of tuples of int, optional
        A partition of the state axes into decoupled blocks (``f`` restricted to a block depends
        only on that block's coordinates; checked by probing). ``None``: one block.
    safe_states : tuple of Box
        Boxes of states the user asserts are safe for ever (from there some control avoids every
        target of Alg. 1 for ever, e.g. "vehicle past the conflict zone" with positive speeds,
        or a rest state). A successor box inside one of them
        needs no further check; any other successor leaving the grid cover is captured. Closed
        boxes: give an open bound next to the target as ``np.nextafter(bound, ±inf)``.
    state_bounds : Box, optional
        A box the states never leave (e.g. speed saturation); enclosures are clipped to it.
    tolerance : float or "auto"
        Absolute outward inflation (state units) of every enclosure box, for rounding and
        integration error. 0 keeps exact index rounding (a box on cell faces meets one cell).
        ``"auto"`` (default): 0 for the closed-form lipschitz enclosure; for the monotone
        enclosure twice the step-doubling estimate of the RK4 error (largest change of the
        node enclosures when ``integration_steps`` is doubled), per axis.
    max_sweeps : int
        Bound on the number of sweeps of the fixed-point iteration.
    """

    grid: Grid
    dt: float
    control_samples: int | tuple[int, ...] = 3
    substeps: int = 4
    integration_steps: int = 4
    enclosure: str = "auto"
    lipschitz: np.ndarray | None = field(default=None, compare=False)
    mixture_resolution: int = 1
    blocks: tuple[tuple[int, ...], ...] | None = None
    safe_states: tuple[Box, ...] = field(default=(), compare=False)
    state_bounds: Box | None = field(default=None, compare=False)
    tolerance: float | str = "auto"
    max_sweeps: int = 100_000
    hold_horizon: float | None = None
    hold_substeps: int = 100

    def __post_init__(self) -> None:
        if not isinstance(self.grid, Grid):
            raise field_error(ConfigError, "grid", "must be an hmhs.sets.Grid", type(self.grid).__name__)
        n = self.grid.dim
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise field_error(ConfigError, "dt", "must be a finite float > 0", self.dt)
        cs = self.control_samples
        cs_t = (cs,) if isinstance(cs, int) else tuple(cs)
        if not cs_t or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in cs_t):
            raise field_error(ConfigError, "control_samples", "must be integers >= 1", cs)
        object.__setattr__(self, "control_samples", cs_t if len(cs_t) > 1 else cs_t[0])
        for name in ("substeps", "integration_steps", "mixture_resolution", "max_sweeps", "hold_substeps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise field_error(ConfigError, name, "must be an integer >= 1", v)
        if self.enclosure not in _ENCLOSURES:
            raise field_error(ConfigError, "enclosure", f"must be one of {list(_ENCLOSURES)}", self.enclosure)
        if self.lipschitz is not None:
            lip = np.asarray(self.lipschitz, dtype=float)
            if lip.shape != (n, n) or not np.all(np.isfinite(lip)) or np.any(lip < 0):
                raise field_error(
                    ConfigError, "lipschitz", f"must be a finite nonnegative ({n}, {n}) matrix", lip.shape
                )
            lip = lip.copy()
            lip.flags.writeable = False
            object.__setattr__(self, "lipschitz", lip)
        if self.blocks is not None:
            blocks = tuple(tuple(int(a) for a in b) for b in self.blocks)
            flat = sorted(a for b in blocks for a in b)
            if flat != list(range(n)) or any(not b for b in blocks):
                raise field_error(ConfigError, "blocks", f"must partition the axes 0..{n - 1}", self.blocks)
            object.__setattr__(self, "blocks", blocks)
        safe = tuple(self.safe_states)
        for i, b in enumerate(safe):
            if not isinstance(b, Box) or b.dim != n or b.is_empty():
                raise field_error(
                    ConfigError, f"safe_states[{i}]", f"must be a non-empty Box of dimension {n}", b
                )
        object.__setattr__(self, "safe_states", safe)
        if self.state_bounds is not None:
            if not isinstance(self.state_bounds, Box) or self.state_bounds.dim != n:
                raise field_error(
                    ConfigError, "state_bounds", f"must be a Box of dimension {n}", self.state_bounds
                )
            if self.state_bounds.is_empty():
                raise field_error(ConfigError, "state_bounds", "must be non-empty")
        if self.hold_horizon is not None and not (
            isinstance(self.hold_horizon, int | float)
            and not isinstance(self.hold_horizon, bool)
            and math.isfinite(self.hold_horizon)
            and self.hold_horizon > 0
        ):
            raise field_error(
                ConfigError, "hold_horizon", "must be a finite float > 0 or None", self.hold_horizon
            )
        if self.hold_horizon is not None and self.enclosure == "lipschitz":
            raise field_error(
                ConfigError, "hold_horizon", "the hold certificate needs enclosure='monotone'", self.enclosure
            )
        if self.tolerance != "auto" and not (
            isinstance(self.tolerance, int | float) and math.isfinite(self.tolerance) and self.tolerance >= 0
        ):
            raise field_error(
                ConfigError, "tolerance", "must be a finite float >= 0 or 'auto'", self.tolerance
            )

    def control_grid(self, control_set: Box) -> np.ndarray:
        """The control samples, shape ``(nu, m)``: a tensor grid over ``U`` with its vertices."""
        m = control_set.dim
        cs = self.control_samples
        counts = (cs,) * m if isinstance(cs, int) else cs
        if len(counts) != m:
            raise field_error(
                ConfigError, "control_samples", f"must give one count per control axis ({m})", cs
            )
        axes = []
        for a in range(m):
            lo, hi = float(control_set.lower[a]), float(control_set.upper[a])
            axes.append(np.array([(lo + hi) / 2]) if counts[a] == 1 else np.linspace(lo, hi, counts[a]))
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m)


# ----------------------------------------------------------------------------------------------
# targets
# ----------------------------------------------------------------------------------------------


def _target_parts(target: Set, grid: Grid) -> tuple[list[Box], np.ndarray | None]:
    """Split ``target`` into exact boxes and one grid mask (union of the GridSet parts)."""
    boxes: list[Box] = []
    mask: list[np.ndarray] = []

    def walk(s: Set) -> None:
        if isinstance(s, Box):
            if not s.is_empty():
                boxes.append(s)
        elif isinstance(s, BoxUnion):
            boxes.extend(b for b in s.boxes if not b.is_empty())
        elif isinstance(s, GridSet):
            if s.grid != grid:
                raise field_error(SetError, "target.grid", f"must equal the settings grid {grid!r}", s.grid)
            if s.outside:
                raise field_error(
                    SetError, "target.outside", "grid targets must not contain points beyond the grid"
                )
            mask.append(np.asarray(s.mask, dtype=bool))
        elif isinstance(s, UnionSet):
            for part in s.sets:
                walk(part)
        else:
            kind = "IntersectionSet" if isinstance(s, IntersectionSet) else type(s).__name__
            raise field_error(
                SetError, "target", "grid Pre needs a Box, BoxUnion, GridSet or a union of these", kind
            )

    if not isinstance(target, Set) or target.dim != grid.dim:
        raise field_error(SetError, "target", f"must be a Set of dimension {grid.dim}", target)
    walk(target)
    m = None
    if mask:
        m = np.logical_or.reduce(mask)
    return boxes, m


class GridCapture(GridSet):
    """A set-sound ``Pre(modes, target)`` computed by one grid operator, with its provenance.

    Fed back as (part of) a target of the *same* operator, for modes ``q̂ ⊇`` its modes ``q̂'``
    and a tube target that contains the one it was computed for, it is tested at the sampling
    instants only (its cells start captured), not along the tubes. Sound because the true
    ``Pre`` is monotone in the modes and the target and idempotent (Prop. 5):
    ``Pre(q̂', T_G) ⊆ Pre(q̂, T)`` for ``T_G ⊆ T``, so ``Pre(q̂, T ∪ Pre(q̂', T_G)) = Pre(q̂, T)``.
    The grid operator becomes idempotent on its own results, and Lemma 1 and the abstraction
    give the same grid sets on acyclic estimators (docs/grid.md, "one fixed point"). Set algebra is :class:`~hmhs.sets.GridSet`'s (a union of two of them is a
    plain GridSet, which is tested along the tubes: sound, less tight).
    """

    def __init__(
        self,
        grid: Grid,
        mask: Any,
        token: object,
        modes: frozenset[str],
        tube_boxes: tuple[Box, ...],
        tube_mask: np.ndarray | None,
    ) -> None:
        super().__init__(grid, mask)
        self.token = token
        self.modes = modes
        self.tube_boxes = tube_boxes
        self.tube_mask = tube_mask


def _box_within(inner: Box, boxes: Sequence[Box]) -> bool:
    return any(np.all(b.lower <= inner.lower) and np.all(inner.upper <= b.upper) for b in boxes)


def _split_target(
    target: Set, grid: Grid, token: object, modes: frozenset[str]
) -> tuple[list[Box], np.ndarray | None]:
    """The target parts tested along the tubes: exact boxes and one grid mask.

    Own earlier results (:class:`GridCapture` of this operator and these modes, whose tube
    target is inside this one) are left out: they are tested at the samples only (the captured
    cells start from :func:`target_cells`, which includes them).
    """
    parts: list[Set] = []

    def walk(s: Set) -> None:
        if isinstance(s, UnionSet):
            for part in s.sets:
                walk(part)
        else:
            parts.append(s)

    walk(target)
    own = [
        p for p in parts if isinstance(p, GridCapture) and p.token is token and p.modes <= modes
    ]
    rest = [p for p in parts if not any(p is o for o in own)]
    boxes, mask = _target_parts(UnionSet(*rest) if len(rest) > 1 else rest[0], grid) if rest else ([], None)
    keep_out = []
    for o in own:
        ok = all(_box_within(b, boxes) for b in o.tube_boxes)
        if o.tube_mask is not None:
            ok = ok and mask is not None and bool(np.all(o.tube_mask <= mask))
        if not ok:
            keep_out.append(o)
    for o in keep_out:  # not provably inside: tested along the tubes like any grid target
        m = np.asarray(o.mask, dtype=bool)
        mask = m if mask is None else (mask | m)
    return boxes, mask


def target_cells(target: Set, grid: Grid, state_bounds: Box | None = None) -> np.ndarray:
    """Cells whose closed box ``node ± h/2`` meets ``target`` (outward rounding), ``grid.shape``.

    Box parts are rounded exactly; GridSet parts on the same grid are taken as they are.
    """
    boxes, mask = _target_parts(target, grid)
    out = np.zeros(grid.shape, dtype=bool) if mask is None else mask.copy()
    x0, h, shape = grid.lower, grid.spacing, np.asarray(grid.shape)
    for b in boxes:
        lo, hi = b.lower.astype(float), b.upper.astype(float)
        if state_bounds is not None:
            lo = np.maximum(lo, state_bounds.lower)
            hi = np.minimum(hi, state_bounds.upper)
            if np.any(lo > hi):
                continue
        with np.errstate(invalid="ignore", over="ignore"):
            i_lo = np.ceil((lo - x0) / h - 0.5)
            i_hi = np.floor((hi - x0) / h + 0.5)
        i_lo = np.clip(np.nan_to_num(i_lo, nan=0, neginf=0, posinf=shape), 0, shape).astype(int)
        i_hi = np.clip(np.nan_to_num(i_hi, nan=-1, neginf=-1, posinf=shape - 1), -1, shape - 1).astype(int)
        if np.any(i_lo > i_hi):
            continue
        out[tuple(slice(a, b_ + 1) for a, b_ in zip(i_lo, i_hi, strict=True))] = True
    return out


# ----------------------------------------------------------------------------------------------
# enclosures (NumPy, per block)
# ----------------------------------------------------------------------------------------------


def _kuhn_simplices(m: int, k: int) -> np.ndarray:
    """Freudenthal-Kuhn subdivision of the simplex of convex weights over ``m`` vertices.

    Returns ``(k^(m-1), m, m)``: for each small simplex, the convex weights of its ``m``
    vertices. The small simplices tile the weight simplex, so their images under
    ``λ ↦ Σ λ_i v_i`` (a linear map) tile ``conv(v_1, ..., v_m)``: an exact cover whose pieces
    have diameter ``diam(conv V) / k`` (Example 3's diagonal velocity sets stay tight).
    """
    d = m - 1
    if d == 0 or k == 1:
        return np.eye(m)[None] if d > 0 else np.ones((1, 1, 1))
    simplices = []
    for base in itertools.product(range(k), repeat=d):
        for perm in itertools.permutations(range(d)):
            z = np.array(base, dtype=float)
            verts = [z.copy()]
            for axis in perm:
                z[axis] += 1
                verts.append(z.copy())
            zs = np.stack(verts)  # (m, d) in z = k * tail sums of the weights
            ordered = np.all(zs[:, :-1] >= zs[:, 1:], axis=1) if d > 1 else np.ones(m, bool)
            if np.all(ordered) and np.all(zs >= 0) and np.all(zs <= k):
                lam = np.empty((m, m))
                lam[:, 0] = 1 - zs[:, 0] / k
                lam[:, 1:d] = (zs[:, :-1] - zs[:, 1:]) / k
                lam[:, d] = zs[:, d - 1] / k
                simplices.append(lam)
    return np.stack(simplices)


@dataclass
class _Block:
    axes: tuple[int, ...]
    shape: tuple[int, ...]
    nodes: np.ndarray  # (nb, db) block-local node coordinates
    pieces: int  # P: boxes covering the velocity set (lipschitz lattice; 1 for monotone)
    succ: np.ndarray  # (nb, nu, P, db, 2) successor boxes at dt
    unsafe_exit: np.ndarray  # (nb, nu, P) bool: successor (partly) beyond the cover
    s_lo: np.ndarray  # (nb, nu, P, db) int32 cell window of the successor
    s_hi: np.ndarray
    safe_in: np.ndarray  # (nb, nu, P, nsafe) bool: successor inside a declared safe box
    box_bits: np.ndarray | None = None  # (nb, nu, P, nbox, W) uint8: tube meets a target box
    win_lo: np.ndarray | None = None  # (nb, nu, P, K, db) tube windows (mask targets, >1 block)
    win_hi: np.ndarray | None = None
    mask_bad: np.ndarray | None = None  # (nb, nu) tube meets the grid target (single block)


def _lipschitz_box_bits(c_lo, c_hi, plo, phi, blo, bhi, tau, K) -> np.ndarray:
    """Substeps ``j`` at which ``[c_lo + t plo, c_hi + t phi]``, ``t ∈ [jτ, (j+1)τ]``, meets a box.

    Shapes: ``c_*`` broadcast to ``plo``/``phi`` ``(nb, nu, P, db)``; boxes ``(nbox, db)``.
    Returns bool ``(nb, nu, P, nbox, K)``.
    """
    shape = np.broadcast_shapes(c_lo.shape, plo.shape)
    c_lo, c_hi = np.broadcast_to(c_lo, shape), np.broadcast_to(c_hi, shape)
    plo, phi = np.broadcast_to(plo, shape), np.broadcast_to(phi, shape)
    out = np.zeros(shape[:-1] + (blo.shape[0], K), dtype=bool)
    j = np.arange(K)
    big = float(K + 1)
    eps = 1e-9  # rounding slack in substep units, towards more hits (sound side)

    def fl(v):
        return np.floor(v + eps * (1 + np.abs(v)))

    def ce(v):
        return np.ceil(v - eps * (1 + np.abs(v)))

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for b in range(blo.shape[0]):
            jl = np.zeros(shape[:-1])
            jh = np.full(shape[:-1], K - 1.0)
            for a in range(shape[-1]):
                # lower end <= box upper: lo_j = c_lo + min(jτ plo, (j+1)τ plo)
                pl, c, top = plo[..., a], c_lo[..., a], bhi[b, a]
                up1 = np.where(pl > 0, fl((top - c) / (pl * tau)), np.where((pl < 0) | (c <= top), big, -1.0))
                lo1 = np.where(pl < 0, ce((c - top) / (-pl * tau)) - 1.0, 0.0)
                # upper end >= box lower: hi_j = c_hi + max(jτ phi, (j+1)τ phi)
                ph, c2, bot = phi[..., a], c_hi[..., a], blo[b, a]
                lo2 = np.where(
                    ph > 0, ce((bot - c2) / (ph * tau)) - 1.0, np.where((ph < 0) | (c2 >= bot), 0.0, big)
                )
                up2 = np.where(ph < 0, fl((c2 - bot) / (-ph * tau)), big)
                lo_all = np.nan_to_num(np.maximum(lo1, lo2), nan=0.0, posinf=big, neginf=0.0)
                up_all = np.nan_to_num(np.minimum(up1, up2), nan=big, posinf=big, neginf=-1.0)
                jl = np.maximum(jl, lo_all)
                jh = np.minimum(jh, up_all)
            out[..., b, :] = (j >= jl[..., None]) & (j <= jh[..., None])
    return out


def _inside(lo: np.ndarray, hi: np.ndarray, s_lo: np.ndarray, s_hi: np.ndarray) -> np.ndarray:
    """Boxes ``[lo, hi]`` (..., db) inside the closed box ``[s_lo, s_hi]``."""
    return np.all((lo >= s_lo) & (hi <= s_hi), axis=-1)


class GridPre:
    """Grid predecessor operator of one system: ``pre(modes, target) -> GridSet`` (Def. 17).

    Call it as the ``pre`` of :func:`hmhs.capture.capture_sets` (Alg. 1, abstraction, Lemma 1):
    the returned sets are sound as *sets* (the true ``Pre`` lies in the union of the marked
    cells), so they can be fed back as targets. :meth:`node_level` gives the tighter node-wise
    result for reports (sound on nodes only).

    Parameters
    ----------
    system : HiddenModeSystem
        Provides ``f(x, q, u, d)``, ``U`` and the per-mode ``D`` (Def. 1).
    settings : GridPreSettings

    Raises
    ------
    ConfigError
        When a structural premise of the chosen enclosure fails a probe (blocks not decoupled,
        ``f`` not cooperative for ``"monotone"``, ``f`` not monotone/affine in ``d``), or ``dt`` is
        too long for the Lipschitz bound.
    """

    def __init__(self, system: Any, settings: GridPreSettings) -> None:
        if not isinstance(settings, GridPreSettings):
            raise field_error(ConfigError, "settings", "must be a GridPreSettings", type(settings).__name__)
        if system.state_dim != settings.grid.dim:
            raise field_error(
                ConfigError,
                "settings.grid",
                f"must have dimension state_dim={system.state_dim}",
                settings.grid.dim,
            )
        self.system = system
        self.settings = settings
        self.controls = settings.control_grid(system.control_set)
        n = system.state_dim
        self.blocks = settings.blocks if settings.blocks is not None else (tuple(range(n)),)
        self._lip: np.ndarray | None = None
        self._tol_cache: dict[frozenset[str], np.ndarray] = {}
        self._cur_tol = np.zeros((1, n))  # successor inflation (nu, n) of the current call
        self._cur_tube_tol = np.zeros((1, n))  # tube inflation (nu, n) of the current call
        self.stats: dict[str, Any] = {}
        self._token = object()  # identifies this operator's results (GridCapture)
        if settings.enclosure == "auto":
            given_lip = settings.lipschitz is not None or settings.mixture_resolution > 1
            self.settings = dataclasses.replace(settings, enclosure="lipschitz" if given_lip else "monotone")
            if not given_lip:
                try:
                    self._probe()
                except ConfigError as exc:
                    if "cooperative" not in str(exc) or settings.hold_horizon is not None:
                        raise
                    self.settings = dataclasses.replace(settings, enclosure="lipschitz")
        self._probe()
        self._u_dep, self._w_dep = self._dependence()

    # -- model access -------------------------------------------------------------------------

    def _vertices(self, modes: frozenset[str]) -> list[tuple[str, np.ndarray]]:
        """(mode, vertex of D_mode) pairs: the extreme disturbance/mode values of f̂ (Def. 10)."""
        out = []
        for q in sorted(modes):
            box = self.system.disturbance_for(q)
            axes = [sorted({float(lo), float(hi)}) for lo, hi in zip(box.lower, box.upper, strict=True)]
            out.extend((q, np.asarray(c, dtype=float)) for c in itertools.product(*axes))
        return out

    def _check_modes(self, modes: Iterable[str]) -> frozenset[str]:
        key = frozenset([modes] if isinstance(modes, str) else modes)
        if not key or not key <= set(self.system.modes):
            raise field_error(
                ModelError, "modes", f"must be a non-empty subset of {list(self.system.modes)}", sorted(key)
            )
        return key

    def _field(self, q: str, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], d.shape[:-1])
        xb = np.broadcast_to(x, shape + x.shape[-1:])
        ub = np.broadcast_to(u, shape + u.shape[-1:])
        db = np.broadcast_to(d, shape + d.shape[-1:])
        return np.broadcast_to(self.system.vector_field(q, xb, ub, db), xb.shape).astype(float)

    def _bounds(self, axes: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        sb = self.settings.state_bounds
        if sb is None:
            return np.full(len(axes), -np.inf), np.full(len(axes), np.inf)
        return (np.asarray(sb.lower, dtype=float)[list(axes)], np.asarray(sb.upper, dtype=float)[list(axes)])

    def _embed(self, axes: Sequence[int], xb: np.ndarray) -> np.ndarray:
        """Full states from block coordinates (other coordinates at a reference point)."""
        g = self.settings.grid
        ref = (g.lower + g.upper) / 2
        if self.settings.state_bounds is not None:
            ref = np.clip(ref, self.settings.state_bounds.lower, self.settings.state_bounds.upper)
        x = np.broadcast_to(ref, xb.shape[:-1] + (g.dim,)).copy()
        x[..., list(axes)] = xb
        return x

    # -- structural probes ----------------------------------------------------------------------

    def _probe(self) -> None:
        """Check the declared structure on random states (fixed seed): blocks, cooperativity, d."""
        rng = np.random.default_rng(12345)
        g = self.settings.grid
        n = g.dim
        x = g.lower + rng.random((48, n)) * (g.upper - g.lower)
        lo_b, hi_b = self._bounds(range(n))
        x = np.clip(x, lo_b, hi_b)
        verts = self._vertices(frozenset(self.system.modes))
        tol = 1e-9
        for u in self.controls:
            for q, d in verts:
                f0 = self._field(q, x, u, d)
                if len(self.blocks) > 1:
                    for b in self.blocks:
                        other = [a for a in range(n) if a not in b]
                        y = x.copy()
                        y[:, other] = (
                            g.lower[other] + rng.random((x.shape[0], len(other))) * (g.upper - g.lower)[other]
                        )
                        y = np.clip(y, lo_b, hi_b)
                        f1 = self._field(q, y, u, d)
                        if not np.allclose(f0[:, list(b)], f1[:, list(b)], rtol=1e-12, atol=tol):
                            raise field_error(
                                ConfigError,
                                "blocks",
                                f"f on block {b} depends on other coordinates",
                                self.blocks,
                            )
                if self.settings.enclosure == "monotone":
                    for j in range(n):
                        y = x.copy()
                        y[:, j] += g.spacing[j] * 1e-3
                        df = self._field(q, y, u, d) - f0
                        df[:, j] = 0.0
                        if np.any(df < -tol * (1 + np.abs(f0))):
                            raise field_error(
                                ConfigError,
                                "enclosure",
                                f"'monotone' needs a cooperative f (df_i/dx_j >= 0, i != j); fails for "
                                f"x{j + 1} in mode {q!r}",
                            )
            for q in self.system.modes:
                box = self.system.disturbance_for(q)
                qv = [d for qq, d in verts if qq == q]
                fv = np.stack([self._field(q, x, u, d) for d in qv])
                lam = rng.random(box.dim)
                dmid = box.lower + lam * (box.upper - box.lower)
                fm = self._field(q, x, u, dmid)
                if self.settings.enclosure == "lipschitz" and self.settings.mixture_resolution > 1:
                    # the lattice cover needs conv(V) ⊇ f(x, D): multilinear = f (affine in d)
                    w = np.ones(len(qv))
                    for i, d in enumerate(qv):
                        for a in range(box.dim):
                            if box.upper[a] > box.lower[a]:
                                w[i] *= lam[a] if d[a] == box.upper[a] else 1 - lam[a]
                    if not np.allclose(np.tensordot(w, fv, axes=1), fm, rtol=1e-9, atol=tol):
                        raise field_error(
                            ConfigError, "mixture_resolution", f"> 1 needs f affine in d; fails in mode {q!r}"
                        )
                lo, hi = fv.min(axis=0), fv.max(axis=0)
                if np.any(fm < lo - tol * (1 + np.abs(lo))) or np.any(fm > hi + tol * (1 + np.abs(hi))):
                    raise field_error(
                        ConfigError,
                        "disturbance_set",
                        f"f must be monotone in d (extremes at the vertices of D); fails in mode {q!r}",
                    )

    def _dependence(self) -> tuple[list[bool], list[bool]]:
        """Per block: does ``f`` on the block vary with the control, with the mode/disturbance?

        Evaluated on every block node for every control sample and every (mode, vertex of D);
        a block with no variation is integrated once (e.g. the uncontrolled vehicle ignores
        ``u``, the controlled one ignores ``d``). Only used when there are several blocks.
        """
        if len(self.blocks) == 1:
            return [True], [True]
        g = self.settings.grid
        verts = self._vertices(frozenset(self.system.modes))
        u_dep, w_dep = [], []
        for axes in self.blocks:
            mesh = np.meshgrid(*[g.axes[a] for a in axes], indexing="ij")
            lo_b, hi_b = self._bounds(axes)
            nodes = np.clip(np.stack(mesh, axis=-1).reshape(-1, len(axes)), lo_b, hi_b)
            x = self._embed(axes, nodes)
            vals = np.stack(
                [np.stack([self._field(q, x, u, d)[:, list(axes)] for q, d in verts]) for u in self.controls]
            )  # (nu, nw, nb, db)
            u_dep.append(bool(np.any(vals != vals[:1])))
            w_dep.append(bool(np.any(vals != vals[:, :1])))
        return u_dep, w_dep

    def lipschitz_matrix(self) -> np.ndarray:
        """The Lipschitz matrix of the lipschitz enclosure (given, or estimated once).

        The estimate is the largest difference quotient ``|f_i(x + h_j e_j) − f_i(x)| / h_j`` over
        neighbouring nodes, all modes, vertices of ``D`` and control samples (exact for
        piecewise-affine ``f`` with kinks on nodes; an estimate otherwise).
        """
        if self.settings.lipschitz is not None:
            return np.asarray(self.settings.lipschitz)
        if self._lip is None:
            g = self.settings.grid
            nodes = g.nodes().reshape(-1, g.dim)
            lip = np.zeros((g.dim, g.dim))
            for u in self.controls:
                for q, d in self._vertices(frozenset(self.system.modes)):
                    f = self._field(q, nodes, u, d).reshape(*g.shape, g.dim)
                    for j in range(g.dim):
                        df = np.abs(np.diff(f, axis=j)) / g.spacing[j]
                        lip[:, j] = np.maximum(lip[:, j], df.reshape(-1, g.dim).max(axis=0))
            self._lip = lip
        return self._lip

    # -- enclosures ---------------------------------------------------------------------------

    def _envelope(self, axes, verts, controls, x_pair: np.ndarray) -> np.ndarray:
        """Kamke envelopes: ``[min_w f(x_lo, w), max_w f(x_hi, w)]`` on the block, (2, nu, nb, db)."""
        x = self._embed(axes, x_pair)[:, :, None]  # (2, nu, 1, nb, n)
        u = controls[None, :, None, None, :]
        lo = hi = None
        for q in sorted({q for q, _ in verts}):
            ds = np.stack([d for qq, d in verts if qq == q])[None, None, :, None, :]
            f = self._field(q, x, u, ds)[..., list(axes)]  # (2, nu, nd, nb, db)
            flo, fhi = f[0].min(axis=1), f[1].max(axis=1)
            lo = flo if lo is None else np.minimum(lo, flo)
            hi = fhi if hi is None else np.maximum(hi, fhi)
        return np.stack([lo, hi])

    def _pass_monotone(
        self, axes, nodes, r0, verts, on_tube, controls, steps=None, horizon=None, substeps=None,
        on_corners=None,
    ):
        """Monotone (Kamke) enclosure, RK4 over the step; calls ``on_tube(k, boxes)``.

        ``horizon``/``substeps`` override ``dt``/``substeps`` (the hold certificate integrates
        over its own horizon); ``on_corners(k, x)`` receives the corners ``(2, nu, nb, db)`` at
        the end of substep ``k``.
        """
        s = self.settings
        K, M = substeps or s.substeps, steps or s.integration_steps
        hs = (horizon or s.dt) / (K * M)
        sb_lo, sb_hi = self._bounds(axes)
        nu = controls.shape[0]
        x = np.stack([np.clip(nodes - r0, sb_lo, sb_hi), np.clip(nodes + r0, sb_lo, sb_hi)])
        x = np.broadcast_to(x[:, None], (2, nu) + nodes.shape).copy()  # (2, nu, nb, db)
        g0 = self._envelope(axes, verts, controls, x)
        for k in range(K):
            t_lo, t_hi = x[0].copy(), x[1].copy()
            for _ in range(M):
                # stages clipped to the invariant box: f is not meant to be used beyond it
                k1 = g0
                k2 = self._envelope(axes, verts, controls, np.clip(x + 0.5 * hs * k1, sb_lo, sb_hi))
                k3 = self._envelope(axes, verts, controls, np.clip(x + 0.5 * hs * k2, sb_lo, sb_hi))
                k4 = self._envelope(axes, verts, controls, np.clip(x + hs * k3, sb_lo, sb_hi))
                xn = np.clip(x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4), sb_lo, sb_hi)
                g1 = self._envelope(axes, verts, controls, xn)
                # tent bound: excursion beyond the endpoints with derivative in [a, b] (samples)
                a, b = np.minimum(k1, g1), np.maximum(k1, g1)
                span = np.where(b - a > 0, b - a, 1.0)
                exc = np.where((a < 0) & (b > 0), hs * b * (-a) / span, 0.0)
                t_lo = np.minimum(t_lo, np.minimum(x[0], xn[0]) - exc[0])
                t_hi = np.maximum(t_hi, np.maximum(x[1], xn[1]) + exc[1])
                x, g0 = xn, g1
            box = np.stack([np.clip(t_lo, sb_lo, sb_hi), np.clip(t_hi, sb_lo, sb_hi)], axis=-1)
            on_tube(k, np.moveaxis(box, 0, 1)[:, :, None])  # (nb, nu, 1, db, 2)
            if on_corners is not None:
                on_corners(k, x)
        succ = np.stack([x[0], x[1]], axis=-1)  # (nu, nb, db, 2)
        return np.moveaxis(succ, 0, 1)[:, :, None]

    def _pass_lipschitz(self, axes, nodes, r0, verts, on_tube, controls, box_bounds=None):
        """Lipschitz enclosure with a lattice cover of conv(V); calls ``on_tube(k, boxes)``."""
        s = self.settings
        K = s.substeps
        lip = self.lipschitz_matrix()[np.ix_(axes, axes)]
        if np.max(np.abs(np.linalg.eigvals(s.dt * lip))) >= 1:
            raise field_error(
                ConfigError,
                "dt",
                "must satisfy dt * spectral_radius(L) < 1 for the Lipschitz enclosure"
                + (
                    " (L estimated from node differences: a discontinuous f, e.g. a saturation "
                    "written with np.where, makes it ~jump/spacing; for a cooperative f use "
                    "enclosure='auto' or 'monotone', which need no Lipschitz constant)"
                    if s.lipschitz is None
                    else ""
                ),
                s.dt,
            )
        x = self._embed(axes, nodes)
        plos, phis = [], []
        for u in controls:
            vals = np.stack([self._field(q, x, u, d)[..., list(axes)] for q, d in verts], axis=1)
            fabs = np.abs(vals).max(axis=1)
            radius = np.linalg.solve(np.eye(len(axes)) - s.dt * lip, (r0 + s.dt * fabs).T).T
            err = radius @ lip.T  # bound on |f(y) - f(node)| along the tube
            k, m = s.mixture_resolution, vals.shape[1]
            if k == 1 or m == 1:
                plo, phi = vals.min(axis=1, keepdims=True), vals.max(axis=1, keepdims=True)
            else:
                pts = np.einsum("psm,nmd->npsd", self._kuhn(m, k), vals)  # small simplices
                plo, phi = pts.min(axis=2), pts.max(axis=2)
            plos.append(plo - err[:, None, :])
            phis.append(phi + err[:, None, :])
        plo = np.stack(plos, axis=1)  # (nb, nu, P, db)
        phi = np.stack(phis, axis=1)
        sb_lo, sb_hi = self._bounds(axes)
        bounded = bool(np.any(np.isfinite(sb_lo)) or np.any(np.isfinite(sb_hi)))

        def clip(a):
            return np.clip(a, sb_lo, sb_hi) if bounded else a

        c_lo = (nodes - r0)[:, None, None, :]
        c_hi = (nodes + r0)[:, None, None, :]
        if box_bounds is not None:
            # fast path for Box targets: the substeps j whose tube box meets a box form an
            # interval (the box ends move monotonically in j), computed in closed form with a
            # rounding slack towards more hits; clipping to state_bounds is skipped (it only
            # shrinks boxes)
            blo, bhi, tol_t = box_bounds
            on_tube(None, _lipschitz_box_bits(c_lo - tol_t, c_hi + tol_t, plo, phi, blo, bhi, s.dt / K, K))
            return np.stack([clip(c_lo + s.dt * plo), clip(c_hi + s.dt * phi)], axis=-1)
        t = np.linspace(0.0, s.dt, K + 1)
        for j in range(K):
            lo = c_lo + np.minimum(t[j] * plo, t[j + 1] * plo)
            hi = c_hi + np.maximum(t[j] * phi, t[j + 1] * phi)
            on_tube(j, np.stack([clip(lo), clip(hi)], axis=-1))
        return np.stack([clip(c_lo + s.dt * plo), clip(c_hi + s.dt * phi)], axis=-1)

    def tolerance_vector(self, modes: Iterable[str]) -> tuple[np.ndarray, np.ndarray]:
        """Inflation ``(successor, tube)`` per control sample and axis, each ``(nu, n)``.

        ``"auto"`` with the monotone enclosure: the node enclosures (successor and every tube
        box, at most 2048 nodes per block) are recomputed with twice the RK4 steps; twice the
        largest change per control sample and axis is used (an a-posteriori estimate of the
        integration error, also at the kinks of saturated fields, where RK4 is first order).
        """
        key = self._check_modes(modes)
        s = self.settings
        n = s.grid.dim
        nu = self.controls.shape[0]
        if s.tolerance != "auto":
            return np.full((nu, n), float(s.tolerance)), np.full((nu, n), float(s.tolerance))
        if s.enclosure != "monotone":
            return np.zeros((nu, n)), np.zeros((nu, n))
        if key in self._tol_cache:
            return self._tol_cache[key]
        g = s.grid
        verts = self._vertices(key)
        tol_s, tol_t = np.zeros((nu, n)), np.zeros((nu, n))
        for bi, axes in enumerate(self.blocks):
            mesh = np.meshgrid(*[g.axes[a] for a in axes], indexing="ij")
            nodes = np.stack(mesh, axis=-1).reshape(-1, len(axes))
            if nodes.shape[0] > 2048:
                nodes = nodes[np.linspace(0, nodes.shape[0] - 1, 2048).astype(int)]
            controls = self.controls if self._u_dep[bi] else self.controls[:1]
            bverts = verts if self._w_dep[bi] else verts[:1]
            runs = []
            for steps in (s.integration_steps, 2 * s.integration_steps):
                tubes: list[np.ndarray] = []
                succ = self._pass_monotone(
                    axes,
                    nodes,
                    np.zeros(len(axes)),
                    bverts,
                    lambda k, t, tubes=tubes: tubes.append(t),
                    controls,
                    steps,
                )
                runs.append(
                    np.concatenate([succ[..., None, :, :]] + [t[..., None, :, :] for t in tubes], axis=-3)
                )
            diff = np.abs(runs[0] - runs[1])  # (nb, nu', 1, 1 + K, db, 2): successor, then tubes
            ds = 2.0 * diff[:, :, :, 0].max(axis=(0, 2, 4))  # (nu', db)
            dt_ = 2.0 * diff.max(axis=(0, 2, 3, 5))
            tol_s[:, list(axes)] = np.broadcast_to(ds, (nu, len(axes)))
            tol_t[:, list(axes)] = np.broadcast_to(dt_, (nu, len(axes)))
        self._tol_cache[key] = (tol_s, tol_t)
        return tol_s, tol_t

    def _kuhn(self, m: int, k: int) -> np.ndarray:
        cache = self.__dict__.setdefault("_kuhn_cache", {})
        if (m, k) not in cache:
            cache[(m, k)] = _kuhn_simplices(m, k)
        return cache[(m, k)]

    def _windows(self, axes, boxes, tol=0.0):
        """Cell windows of boxes (..., db, 2): (beyond-cover flag, i_lo, i_hi, wholly-outside flag)."""
        g = self.settings.grid
        ax = list(axes)
        x0, h = g.lower[ax], g.spacing[ax]
        n = np.asarray([g.shape[a] for a in axes])
        with np.errstate(invalid="ignore", over="ignore"):
            i_lo = np.floor((boxes[..., 0] - tol - x0) / h + 0.5)
            i_hi = np.maximum(np.ceil((boxes[..., 1] + tol - x0) / h - 0.5), i_lo)
        beyond = np.any((i_lo < 0) | (i_hi > n - 1), axis=-1)
        outside = np.any((i_lo > n - 1) | (i_hi < 0), axis=-1)
        i_lo = np.clip(np.nan_to_num(i_lo, nan=0.0), 0, n - 1).astype(np.int32)
        i_hi = np.clip(np.nan_to_num(i_hi, nan=0.0), 0, n - 1).astype(np.int32)
        return beyond, i_lo, i_hi, outside

    def _enclose(self, modes: frozenset[str], point: bool, boxes: list[Box], mask: np.ndarray | None):
        """Per block: successor windows, safe-state bits and tube-vs-target hits (one pass)."""
        s = self.settings
        g = s.grid
        verts = self._vertices(modes)
        nu = self.controls.shape[0]
        self._cur_tol, self._cur_tube_tol = self.tolerance_vector(modes)
        psum = _prefix_sum(mask) if mask is not None else None
        single = len(self.blocks) == 1
        out = []
        for axes in self.blocks:
            ax = list(axes)
            shape = tuple(g.shape[a] for a in axes)
            mesh = np.meshgrid(*[g.axes[a] for a in axes], indexing="ij")
            nodes = np.stack(mesh, axis=-1).reshape(-1, len(axes))
            r0 = np.zeros(len(axes)) if point else g.spacing[ax] / 2
            bits: list[np.ndarray] = []
            wins: list[tuple[np.ndarray, np.ndarray]] = []
            mask_bad = np.zeros((nodes.shape[0], nu), dtype=bool) if (single and mask is not None) else None

            def on_tube(k, tube, ax=ax, wins=wins, bits=bits, mask_bad=mask_bad, axes=axes):
                # (nu, db) -> broadcast over (nb, nu, P, db, 2)
                tol_b = self._cur_tube_tol[:, ax][None, :, None, :, None] * np.array([-1.0, 1.0])
                tube = tube + tol_b if np.any(tol_b) else tube
                if boxes:
                    lo = tube[..., 0][..., None, :]  # (nb, nu, P, 1, db)
                    hi = tube[..., 1][..., None, :]
                    bits.append(np.all((lo <= self._bhi[:, ax]) & (hi >= self._blo[:, ax]), axis=-1))
                if mask is not None:
                    _, lo_i, hi_i, outside = self._windows(axes, tube)
                    if single:
                        cnt = _box_counts(psum, np.asarray(g.shape, dtype=np.int64), lo_i, hi_i)
                        mask_bad |= np.any((cnt > 0) & ~outside, axis=2)
                    else:
                        hi_i = np.where(outside[..., None], -1, hi_i)  # empty window
                        wins.append((lo_i, hi_i))

            self._blo = np.stack([b.lower for b in boxes]).astype(float) if boxes else None
            self._bhi = np.stack([b.upper for b in boxes]).astype(float) if boxes else None
            bi = self.blocks.index(axes)
            controls = self.controls if self._u_dep[bi] else self.controls[:1]
            bverts = verts if self._w_dep[bi] else verts[:1]

            def widen(k, tube, on_tube=on_tube):  # a control-free block: same tube for every u
                on_tube(k, np.broadcast_to(tube, (tube.shape[0], nu) + tube.shape[2:]))

            cb = on_tube if self._u_dep[bi] else widen
            if s.enclosure == "monotone":
                succ = self._pass_monotone(axes, nodes, r0, bverts, cb, controls)
            elif boxes and mask is None:

                def keep_bits(_, allk, bits=bits, nu=nu):
                    bits.append(np.broadcast_to(allk, (allk.shape[0], nu) + allk.shape[2:]))

                tol_t = self._cur_tube_tol[: controls.shape[0], ax][None, :, None, :]
                succ = self._pass_lipschitz(
                    axes, nodes, r0, bverts, keep_bits, controls, (self._blo[:, ax], self._bhi[:, ax], tol_t)
                )
            else:
                succ = self._pass_lipschitz(axes, nodes, r0, bverts, cb, controls)
            succ = np.broadcast_to(succ, (succ.shape[0], nu) + succ.shape[2:])
            tol_succ = self._cur_tol[:, ax][None, :, None, :]
            beyond, s_lo, s_hi, _ = self._windows(axes, succ, tol_succ)
            if s.safe_states:
                sb_lo, sb_hi = self._bounds(axes)
                infl = np.clip(
                    succ + tol_succ[..., None] * np.array([-1.0, 1.0]), sb_lo[:, None], sb_hi[:, None]
                )
                safe_in = np.stack(
                    [
                        _inside(
                            infl[..., 0],
                            infl[..., 1],
                            np.asarray(sb.lower, float)[ax],
                            np.asarray(sb.upper, float)[ax],
                        )
                        for sb in s.safe_states
                    ],
                    axis=-1,
                )
            else:
                safe_in = np.zeros(succ.shape[:3] + (0,), dtype=bool)
            blk = _Block(axes, shape, nodes, succ.shape[2], succ, beyond, s_lo, s_hi, safe_in)
            if boxes:
                # (nb, nu, P, nbox, K): per-substep list, or one array from the fast path
                allk = bits[0] if (len(bits) == 1 and bits[0].ndim == 5) else np.stack(bits, axis=-1)
                packed = np.packbits(allk, axis=-1)
                pad = (-packed.shape[-1]) % 8
                packed = np.concatenate([packed, np.zeros(packed.shape[:-1] + (pad,), np.uint8)], axis=-1)
                blk.box_bits = np.ascontiguousarray(packed).view(np.uint64)
            if mask is not None:
                if single:
                    blk.mask_bad = mask_bad
                else:
                    blk.win_lo = np.stack([w[0] for w in wins], axis=3)
                    blk.win_hi = np.stack([w[1] for w in wins], axis=3)
            out.append(blk)
        return out

    # -- the operator -------------------------------------------------------------------------

    def _tube_bad(
        self, blocks: list[_Block], nbox: int, use_mask: bool, mask: np.ndarray | None
    ) -> np.ndarray:
        """(N, nu) bool: some piece combination's tube may meet the target during the step."""
        g = self.settings.grid
        nu = self.controls.shape[0]
        packs = _pack(blocks)
        out = np.zeros((g.size, nu), dtype=np.bool_)
        if nbox:
            bits = _pad_stack([b.box_bits for b in blocks])
        else:
            bits = np.zeros((len(blocks), 1, 1, 1, 0, 1), dtype=np.uint64)
        multi_mask = use_mask and len(blocks) > 1
        if multi_mask:
            w_lo = _pad_stack([b.win_lo for b in blocks])
            w_hi = _pad_stack([b.win_hi for b in blocks])
            psum = _prefix_sum(mask)
        else:
            w_lo = w_hi = np.zeros((len(blocks), 1, 1, 1, 1, 1), dtype=np.int32)
            psum = np.zeros(1, dtype=np.int64)
        _tube_kernel(
            np.asarray(g.shape, dtype=np.int64),
            packs["axes"],
            packs["ndim"],
            packs["bshape"],
            packs["npieces"],
            bits,
            nbox,
            multi_mask,
            psum,
            w_lo,
            w_hi,
            out,
        )
        if use_mask and len(blocks) == 1:
            out |= blocks[0].mask_bad
        return out

    def _kernel_args(self, blocks: list[_Block]):
        packs = _pack(blocks)
        return (
            np.asarray(self.settings.grid.shape, dtype=np.int64),
            packs["axes"],
            packs["ndim"],
            packs["bshape"],
            packs["npieces"],
            packs["unsafe_exit"],
            packs["s_lo"],
            packs["s_hi"],
            packs["safe_in"],
        )

    def _prepare(self, modes: frozenset[str], target: Set, point: bool):
        g = self.settings.grid
        boxes, mask = _split_target(target, g, self._token, modes)
        blocks = self._enclose(modes, point, boxes, mask)
        tube_bad = self._tube_bad(blocks, len(boxes), mask is not None, mask)
        # per (node, control) status for the kernels: 0 = check the successor, 1 = the tube may
        # meet the target, 2 = the hold certificate proves the sample safe for ever
        status = tube_bad.astype(np.int8)
        if self.settings.hold_horizon is not None:
            nodes = g.nodes().reshape(-1, g.dim)
            r0 = np.zeros(g.dim) if point else g.spacing / 2
            hold = self.hold_certificate(modes, nodes, r0, self.controls, boxes, mask)
            status[hold & ~tube_bad] = 2
        return blocks, status

    def hold_certificate(
        self,
        modes: frozenset[str],
        nodes: np.ndarray,
        r0: np.ndarray,
        controls: np.ndarray,
        boxes: list[Box],
        mask: np.ndarray | None,
    ) -> np.ndarray:
        """Which controls, held *for ever* from the boxes ``nodes ± r0``, provably avoid the target.

        The exit-time certificate that removes the drift near rest (docs/grid.md, "hold
        certificate"): the monotone (Kamke) enclosure of the box is integrated with the control
        held for ``hold_horizon`` seconds in ``hold_substeps`` tube boxes. The control is
        certified when, at the end of some substep ``k``, the enclosure box ``B_k`` (inflated by
        its integration-error estimate, clipped to ``state_bounds``) is *robustly invariant*
        (its lower corner a sub-equilibrium, ``min_w f(B_k.lo, u, w) >= 0``, and its upper
        corner a super-equilibrium, ``max_w f(B_k.hi, u, w) <= 0``, componentwise: for a
        cooperative ``f`` every solution from ``B_k`` then stays in ``B_k``, Kamke) and meets
        no target, and the tube boxes of the substeps ``0..k`` meet no target either. No
        re-gridding happens, so no drift. Integration error: twice the change of the corners
        when the RK4 steps are doubled (or the numeric ``tolerance``), per node, control,
        substep and axis; the tube boxes are inflated by the larger error of their two ends.

        Parameters
        ----------
        modes : frozenset of str
        nodes : array (N, n)
            Box centres (grid nodes or a measured state).
        r0 : array (n,)
            Box half-widths (``spacing / 2`` for cells, 0 for points).
        controls : array (nu, m)
        boxes, mask
            The target (exact boxes, grid mask), as split by ``_target_parts``.

        Returns
        -------
        bool array (N, nu)
        """
        tube, inv_box, invariant = self._hold_flow(modes, nodes, r0, controls)
        hit_tube = self._box_hits(tube, boxes, mask)  # (S, N, nu)
        ok = invariant & ~self._box_hits(inv_box, boxes, mask)  # (S, N, nu)
        clear = np.logical_and.accumulate(~hit_tube, axis=0)
        return np.any(ok & clear, axis=0)

    def _hold_flow(self, modes, nodes, r0, controls):
        """Target-independent part of :meth:`hold_certificate` (memoised for grid nodes)."""
        key = (modes, nodes.tobytes(), r0.tobytes(), controls.tobytes())
        cache = self.__dict__.setdefault("_hold_cache", {})
        if key in cache:
            return cache[key]
        s = self.settings
        g = s.grid
        axes = tuple(range(g.dim))
        verts = self._vertices(modes)
        S, T = s.hold_substeps, float(s.hold_horizon)
        sb_lo, sb_hi = self._bounds(axes)
        runs = []
        for steps in (s.integration_steps, 2 * s.integration_steps):
            corners: list[np.ndarray] = []
            tubes: list[np.ndarray] = []
            self._pass_monotone(
                axes, nodes, r0, verts, lambda k, t, tubes=tubes: tubes.append(t[:, :, 0]), controls,
                steps=steps, horizon=T, substeps=S,
                on_corners=lambda k, x, corners=corners: corners.append(x.copy()),
            )
            runs.append((np.stack(corners), np.stack(tubes)))  # (S, 2, nu, N, n), (S, N, nu, n, 2)
        (c1, _), (c2, tube) = runs
        if s.tolerance == "auto":
            err = 2.0 * np.abs(c2 - c1)  # (S, 2, nu, N, n)
        else:
            err = np.full(c2.shape, float(s.tolerance))
        e_end = np.maximum(err[:, 0], err[:, 1])  # (S, nu, N, n)
        e_start = np.concatenate([np.zeros_like(e_end[:1]), e_end[:-1]])
        e_tube = np.moveaxis(np.maximum(e_start, e_end), 1, 2)[..., None]  # (S, N, nu, n, 1)
        tube = np.clip(tube + e_tube * np.array([-1.0, 1.0]), sb_lo[:, None], sb_hi[:, None])
        lo = np.clip(c2[:, 0] - err[:, 0], sb_lo, sb_hi)  # (S, nu, N, n)
        hi = np.clip(c2[:, 1] + err[:, 1], sb_lo, sb_hi)
        nu, N = controls.shape[0], nodes.shape[0]
        pair = np.stack([lo, hi]).transpose(0, 2, 1, 3, 4).reshape(2, nu, S * N, g.dim)
        env = self._envelope(axes, verts, controls, pair).reshape(2, nu, S, N, g.dim)
        invariant = np.all(env[0] >= 0, axis=-1) & np.all(env[1] <= 0, axis=-1)  # (nu, S, N)
        inv_box = np.moveaxis(np.stack([lo, hi], axis=-1), 1, 2)  # (S, N, nu, n, 2)
        out = (tube, inv_box, np.moveaxis(invariant, 0, 2))
        if nodes.shape[0] > 1:  # grid passes are reused by Alg. 1; single states are not
            cache[key] = out
        return out

    def _box_hits(self, box: np.ndarray, boxes: list[Box], mask: np.ndarray | None) -> np.ndarray:
        """Boxes ``(..., n, 2)`` that meet the target (Box parts exactly, grid parts by cells)."""
        g = self.settings.grid
        hit = np.zeros(box.shape[:-2], dtype=bool)
        for b in boxes:
            hit |= np.all((box[..., 0] <= b.upper) & (box[..., 1] >= b.lower), axis=-1)
        if mask is not None:
            _, lo_i, hi_i, outside = self._windows(tuple(range(g.dim)), box)
            cnt = _box_counts(_prefix_sum(mask), np.asarray(g.shape, dtype=np.int64), lo_i, hi_i)
            hit |= (cnt > 0) & ~outside
        return hit

    def _solve(self, modes: frozenset[str], target: Set) -> np.ndarray:
        g = self.settings.grid
        blocks, tube_bad = self._prepare(modes, target, point=False)
        captured = target_cells(target, g, self.settings.state_bounds).reshape(-1).copy()
        sweeps = _sweep_kernel(*self._kernel_args(blocks), tube_bad, captured, self.settings.max_sweeps)
        if sweeps >= self.settings.max_sweeps:
            raise field_error(
                ConfigError, "max_sweeps", "the grid fixed point was not reached within max_sweeps", sweeps
            )
        self.stats = {"sweeps": int(sweeps), "exits": self._exits(blocks, tube_bad)}
        return captured

    def _exits(self, blocks: list[_Block], status: np.ndarray) -> np.ndarray:
        """Nodes with a control sample whose tube avoids the target but whose successor leaves
        the grid cover (so the edge, not the target, decides that sample)."""
        g = self.settings.grid
        idx = np.indices(g.shape).reshape(g.dim, -1)
        out = np.zeros(status.shape, dtype=bool)
        for b in blocks:
            flat = np.ravel_multi_index(tuple(idx[a] for a in b.axes), b.shape)
            out |= np.any(b.unsafe_exit, axis=2)[flat]
        return np.any(out & (status == 0), axis=1).reshape(g.shape)

    def __call__(self, modes: Iterable[str], target: Set) -> GridCapture:
        """``Pre(modes, target)`` as a set-sound GridSet (every cell that may be captured)."""
        key = self._check_modes(modes)
        g = self.settings.grid
        captured = self._solve(key, target).reshape(g.shape)
        self._warn_edges(key, captured, target_cells(target, g, self.settings.state_bounds))
        boxes, mask = _split_target(target, g, self._token, key)
        return GridCapture(g, captured, self._token, key, tuple(boxes), mask)

    def _warn_edges(self, modes: frozenset[str], captured: np.ndarray, target: np.ndarray) -> None:
        """Warn when the result fills the grid or reaches a face beyond which states exist."""
        g = self.settings.grid
        label = "{" + ",".join(sorted(modes)) + "}"
        if captured.all() and not target.all():
            warnings.warn(
                f"Pre({label}, target) fills the grid: every cell is captured. Typical cause: the "
                "re-gridding drift of slow or resting states (no cell certified safe); set "
                "hold_horizon (certifies 'hold a control for ever', e.g. brake and stay), declare "
                "safe_states (exits), or check that some state can avoid the target",
                GridEdgeWarning,
                stacklevel=3,
            )
            return
        exits = self.stats.get("exits")
        if exits is None:
            return
        edge = captured & ~target & exits
        if edge.any():
            where = np.unravel_index(np.flatnonzero(edge)[0], g.shape)
            x = [float(g.axes[a][i]) for a, i in enumerate(where)]
            warnings.warn(
                f"Pre({label}, target) touches the grid edge: {int(edge.sum())} captured cells "
                f"(e.g. the node {x}) have a successor leaving the grid, which counts as captured; "
                "they may be captured only because of the edge: enlarge the grid or declare "
                "safe_states beyond it",
                GridEdgeWarning,
                stacklevel=3,
            )

    def node_level(self, modes: Iterable[str], target: Set, cells: GridSet | None = None) -> GridSet:
        """``Pre(modes, target)`` refined at the nodes: sound at every node (not between them).

        One more game step from each node *point* against the set-sound cell result ``cells``
        (computed when not given): a node is left out when some control sample keeps its tube
        off ``target`` and its successor in safe cells. Use it for reports and comparisons; feed
        :meth:`__call__`'s sets to Alg. 1.
        """
        key = self._check_modes(modes)
        g = self.settings.grid
        if cells is None:
            captured = self._solve(key, target)
        else:
            if not isinstance(cells, GridSet) or cells.grid != g:
                raise field_error(SetError, "cells", "must be a GridSet on the settings grid", cells)
            captured = np.asarray(cells.mask, dtype=bool).reshape(-1).copy()
        blocks, tube_bad = self._prepare(key, target, point=True)
        out = np.zeros(g.size, dtype=np.bool_)
        _node_kernel(*self._kernel_args(blocks), tube_bad, captured, out)
        return GridSet(g, out.reshape(g.shape))

    def with_step(self, dt: float, substeps: int | None = None) -> GridPre:
        """The same operator with another step ``dt`` (e.g. a supervisor's sampling period)."""
        settings = dataclasses.replace(self.settings, dt=dt, substeps=substeps or self.settings.substeps)
        return GridPre(self.system, settings)


# ----------------------------------------------------------------------------------------------
# packing and numba kernels
# ----------------------------------------------------------------------------------------------


def _pad_stack(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Stack arrays of equal ndim into one, zero-padded to the largest extent of every axis."""
    shape = tuple(max(a.shape[i] for a in arrays) for i in range(arrays[0].ndim))
    out = np.zeros((len(arrays),) + shape, dtype=arrays[0].dtype)
    for i, a in enumerate(arrays):
        out[(i,) + tuple(slice(0, s) for s in a.shape)] = a
    return out


def _pack(blocks: list[_Block]) -> dict[str, np.ndarray]:
    nd_max = max(len(b.axes) for b in blocks)
    axes = np.full((len(blocks), nd_max), -1, dtype=np.int64)
    bshape = np.ones((len(blocks), nd_max), dtype=np.int64)
    for i, b in enumerate(blocks):
        axes[i, : len(b.axes)] = b.axes
        bshape[i, : len(b.axes)] = b.shape
    return {
        "axes": axes,
        "ndim": np.asarray([len(b.axes) for b in blocks], dtype=np.int64),
        "bshape": bshape,
        "npieces": np.asarray([b.pieces for b in blocks], dtype=np.int64),
        "unsafe_exit": _pad_stack([b.unsafe_exit for b in blocks]),
        "s_lo": _pad_stack([b.s_lo for b in blocks]),
        "s_hi": _pad_stack([b.s_hi for b in blocks]),
        "safe_in": _pad_stack([b.safe_in for b in blocks]),
    }


def _prefix_sum(mask: np.ndarray) -> np.ndarray:
    """Summed-area table of ``mask`` with a zero border, flattened (C order), shape+1 per axis."""
    ps = np.zeros(tuple(s + 1 for s in mask.shape), dtype=np.int64)
    ps[tuple(slice(1, None) for _ in mask.shape)] = mask
    for a in range(mask.ndim):
        ps = np.cumsum(ps, axis=a)
    return ps.reshape(-1)


def _box_counts(psum: np.ndarray, shape: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Marked cells in the inclusive index boxes ``[lo, hi]`` (..., n), vectorised; 0 if empty."""
    n = shape.size
    strides = np.ones(n, dtype=np.int64)
    for a in range(n - 2, -1, -1):
        strides[a] = strides[a + 1] * (shape[a + 1] + 1)
    total = np.zeros(lo.shape[:-1], dtype=np.int64)
    for corner in range(1 << n):
        idx = np.zeros(lo.shape[:-1], dtype=np.int64)
        sign = 1
        for a in range(n):
            if (corner >> a) & 1:
                idx += (hi[..., a].astype(np.int64) + 1) * strides[a]
            else:
                idx += lo[..., a].astype(np.int64) * strides[a]
                sign = -sign
        total += sign * psum[idx]
    return np.where(np.all(hi >= lo, axis=-1), total, 0)


@njit(cache=True)
def _box_count(psum, shape, lo, hi):
    """Marked cells in the inclusive index box [lo, hi] from the summed-area table."""
    n = shape.size
    total = 0
    for a in range(n):
        if hi[a] < lo[a]:
            return 0
    for corner in range(1 << n):
        idx = 0
        sign = 1
        stride = 1
        for a in range(n - 1, -1, -1):
            if (corner >> a) & 1:
                c = hi[a] + 1
            else:
                c = lo[a]
                sign = -sign
            idx += c * stride
            stride *= shape[a] + 1
        total += sign * psum[idx]
    return total


@njit(cache=True)
def _unravel(flat, shape, out):
    for a in range(shape.size - 1, -1, -1):
        out[a] = flat % shape[a]
        flat //= shape[a]


@njit(cache=True)
def _block_flat(idx, axes, ndim, bshape, b):
    f = 0
    for j in range(ndim[b]):
        f = f * bshape[b, j] + idx[axes[b, j]]
    return f


@njit(cache=True)
def _tube_kernel(shape, axes, ndim, bshape, npieces, bits, nbox, use_mask, psum, w_lo, w_hi, out):
    """out[node, u]: for some piece combination and substep the product tube meets the target.

    Box targets: per block, bit k of ``bits`` says the block's tube box at substep k meets the
    box's projection; the product box meets the box iff every block's does (AND over blocks).
    Grid targets with several blocks: the product window at each substep, summed-area query.
    """
    n = shape.size
    nblk = ndim.size
    N = out.shape[0]
    nu = out.shape[1]
    W = bits.shape[5]
    K = w_lo.shape[4]
    idx = np.zeros(n, dtype=np.int64)
    bflat = np.zeros(nblk, dtype=np.int64)
    combo = np.zeros(nblk, dtype=np.int64)
    lo = np.zeros(n, dtype=np.int64)
    hi = np.zeros(n, dtype=np.int64)
    ncombo = 1
    for b in range(nblk):
        ncombo *= npieces[b]
    for flat in range(N):
        _unravel(flat, shape, idx)
        for b in range(nblk):
            bflat[b] = _block_flat(idx, axes, ndim, bshape, b)
        for iu in range(nu):
            bad = False
            for c in range(ncombo):
                r = c
                for b in range(nblk):
                    combo[b] = r % npieces[b]
                    r //= npieces[b]
                for ib in range(nbox):
                    for w in range(W):
                        acc = np.uint64(0xFFFFFFFFFFFFFFFF)
                        for b in range(nblk):
                            acc &= bits[b, bflat[b], iu, combo[b], ib, w]
                        if acc != 0:
                            bad = True
                            break
                    if bad:
                        break
                if not bad and use_mask:
                    for k in range(K):
                        for b in range(nblk):
                            for j in range(ndim[b]):
                                a = axes[b, j]
                                lo[a] = w_lo[b, bflat[b], iu, combo[b], k, j]
                                hi[a] = w_hi[b, bflat[b], iu, combo[b], k, j]
                        if _box_count(psum, shape, lo, hi) > 0:
                            bad = True
                            break
                if bad:
                    break
            out[flat, iu] = bad


@njit(cache=True)
def _window_captured(captured, shape, lo, hi):
    """Whether any cell in the inclusive index box [lo, hi] is captured (early exit)."""
    n = shape.size
    cur = lo.copy()
    strides = np.ones(n, dtype=np.int64)
    for a in range(n - 2, -1, -1):
        strides[a] = strides[a + 1] * shape[a + 1]
    while True:
        f = 0
        for a in range(n):
            f += cur[a] * strides[a]
        if captured[f]:
            return True
        a = n - 1
        while a >= 0:
            cur[a] += 1
            if cur[a] <= hi[a]:
                break
            cur[a] = lo[a]
            a -= 1
        if a < 0:
            return False


@njit(cache=True)
def _control_ok(
    iu, bflat, combo, lo, hi, shape, axes, ndim, npieces, unsafe_exit, s_lo, s_hi, safe_in, captured
):
    """Every successor piece combination ends in a safe state or in safe cells only."""
    nblk = ndim.size
    nsafe = safe_in.shape[4]
    ncombo = 1
    for b in range(nblk):
        ncombo *= npieces[b]
    for c in range(ncombo):
        r = c
        for b in range(nblk):
            combo[b] = r % npieces[b]
            r //= npieces[b]
        in_safe = False
        for s in range(nsafe):
            allb = True
            for b in range(nblk):
                if not safe_in[b, bflat[b], iu, combo[b], s]:
                    allb = False
                    break
            if allb:
                in_safe = True
                break
        if in_safe:
            continue
        for b in range(nblk):
            if unsafe_exit[b, bflat[b], iu, combo[b]]:
                return False
        for b in range(nblk):
            for j in range(ndim[b]):
                a = axes[b, j]
                lo[a] = s_lo[b, bflat[b], iu, combo[b], j]
                hi[a] = s_hi[b, bflat[b], iu, combo[b], j]
        if _window_captured(captured, shape, lo, hi):
            return False
    return True


@njit(cache=True)
def _sweep_kernel(
    shape, axes, ndim, bshape, npieces, unsafe_exit, s_lo, s_hi, safe_in, tube_bad, captured, max_sweeps
):
    """Gauss-Seidel sweeps (alternating direction) until no cell changes; returns the count.

    In-place updates only ever add cells justified by cells already captured, so they stay
    below the least fixed point and stop exactly on it (monotone operator, finite lattice).
    """
    n = shape.size
    nblk = ndim.size
    N = captured.shape[0]
    idx = np.zeros(n, dtype=np.int64)
    bflat = np.zeros(nblk, dtype=np.int64)
    combo = np.zeros(nblk, dtype=np.int64)
    lo = np.zeros(n, dtype=np.int64)
    hi = np.zeros(n, dtype=np.int64)
    sweeps = 0
    changed = True
    while changed and sweeps < max_sweeps:
        changed = False
        for step in range(N):
            flat = step if sweeps % 2 == 0 else N - 1 - step
            if captured[flat]:
                continue
            safe = _some_control_safe(
                flat, idx, bflat, combo, lo, hi, shape, axes, ndim, bshape, npieces, unsafe_exit,
                s_lo, s_hi, safe_in, tube_bad, captured,
            )
            if not safe:
                captured[flat] = True
                changed = True
        sweeps += 1
    return sweeps


@njit(cache=True)
def _some_control_safe(
    flat, idx, bflat, combo, lo, hi, shape, axes, ndim, bshape, npieces, unsafe_exit,
    s_lo, s_hi, safe_in, tube_bad, captured,
):
    """True iff some control sample keeps cell/node ``flat`` out of the captured cells for a step."""
    _unravel(flat, shape, idx)
    for b in range(ndim.size):
        bflat[b] = _block_flat(idx, axes, ndim, bshape, b)
    for iu in range(tube_bad.shape[1]):
        st = tube_bad[flat, iu]
        if st == 1:  # the tube may meet the target
            continue
        if st == 2:  # hold certificate: this sample held for ever is safe
            return True
        if _control_ok(iu, bflat, combo, lo, hi, shape, axes, ndim, npieces, unsafe_exit,
                       s_lo, s_hi, safe_in, captured):
            return True
    return False


@njit(cache=True)
def _node_kernel(
    shape, axes, ndim, bshape, npieces, unsafe_exit, s_lo, s_hi, safe_in, tube_bad, captured, out
):
    """One step from the node points against the fixed-point cells (node-level refinement)."""
    n = shape.size
    nblk = ndim.size
    N = captured.shape[0]
    idx = np.zeros(n, dtype=np.int64)
    bflat = np.zeros(nblk, dtype=np.int64)
    combo = np.zeros(nblk, dtype=np.int64)
    lo = np.zeros(n, dtype=np.int64)
    hi = np.zeros(n, dtype=np.int64)
    for flat in range(N):
        if not captured[flat]:
            out[flat] = False
            continue
        out[flat] = not _some_control_safe(
            flat, idx, bflat, combo, lo, hi, shape, axes, ndim, bshape, npieces, unsafe_exit,
            s_lo, s_hi, safe_in, tube_bad, captured,
        )


# ----------------------------------------------------------------------------------------------
# functional front doors
# ----------------------------------------------------------------------------------------------


def grid_pre_operator(system: Any, settings: GridPreSettings) -> Callable[[frozenset[str], Set], GridSet]:
    """A ``pre(modes, target) -> GridSet`` callable for :func:`hmhs.capture.capture_sets`."""
    return GridPre(system, settings)


def grid_pre(
    system: Any, modes: Iterable[str], target: Set, settings: GridPreSettings, node_level: bool = False
) -> GridSet:
    """``Pre(modes, target)`` on the grid (set-sound; ``node_level=True``: node-sound, tighter)."""
    op = GridPre(system, settings)
    return op.node_level(modes, target) if node_level else op(modes, target)
