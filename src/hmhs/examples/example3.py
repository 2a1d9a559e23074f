"""Example 3 of Sec. VII (Fig. 2): when the estimator adds conservatism (Assumption 1 fails).

Two modes without transitions, ``q̄o = {q1, q2}``, ``x ∈ R²``, ``Bad = [1, 2] × [1, 2]``:

- eq. (5): ``ẋ = (2, 1) u`` in q1, ``ẋ = (1, 2) u`` in q2;
- eq. (6): the same plus ``(1, 1) d``, ``d ∈ [0, 1]``.

Choice of the input range (see ``shared/paper/NOTES.md``): taken literally, ``u ∈ [0, 1]`` lets
the controller stop (``u = 0``) and every capture set of eq. (5) would be ``Bad`` itself. We
use ``u ∈ [u_min, 1]`` with ``u_min = 0.05`` (default) so that the flow never stops.

Two readings of ``u``:

``reading="control"`` (Def. 17: the controller picks ``u``). Against every feedback the
    disturbance can keep the direction ``a_i + θ (1, 1)`` for any ``θ ∈ [0, d_max]`` (take
    ``d = θ u``), and ``u ≡ 1`` realises nothing else, so
    ``Pre(q_i, Bad) = {x : (Bad − x) ∩ cone(a_i, a_i + d_max (1, 1)) ≠ ∅}`` with ``a_1 = (2, 1)``,
    ``a_2 = (1, 2)`` (a strip for eq. (5), a wedge for eq. (6)); with the mode switching inside
    ``q̂o`` (Def. 10 (iii)) the directions fill ``cone((2, 1), (1, 2))`` (the wedge of Fig. 2).
    None of this depends on ``u_min > 0``; with ``u_min = 0`` the controller can stop and eq. (5)
    collapses to ``Bad``. Here Assumption 1 fails for both variants: with ``d_max = 1`` the
    per-mode wedges leave a gap around the diagonal, so a point like ``(−3, −3)`` is in
    ``Ĉ_q̂o = Pre(q̂o, Bad)`` but in neither ``Pre(q_i, Bad)``.

``reading="uncontrolled"`` (the reading under which the paper's text and Fig. 2 hold: ``u`` is a
    speed the controller does not choose, treated as a disturbance ``s ∈ [u_min, 1]``). Then
    ``Pre(q1, Bad)`` uses ``cone((2, 1), (2 u_min + d_max, u_min + d_max))`` and the two per-mode
    cones of eq. (6) leave only a gap of angular width ``O(u_min)`` around the diagonal: on the
    figure window ``[−4, 3]²`` the union equals the wedge (``C = Ĉ``) for ``u_min < 1/4``, and
    exactly for ``u_min = 0``; eq. (5) keeps its two strips (``C ≠ Ĉ``).

Since the modes never switch and are told apart at once by the measured flow for ``u > 0``
(Assumption 2), ``C_q̂o = Pre(q1, Bad) ∪ Pre(q2, Bad)`` (the paper's argument), while
``Ĉ_q̂o = Pre(q̂o, Bad)`` (Lemma 1). The analytic sets are relaxed (convexified) cones, the
closure of the switched system's reachable set; the grid sets (``hmhs.pre.grid``) contain them
node by node.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, StateError, field_error
from hmhs.model import HiddenModeSystem
from hmhs.sets import Box, Grid, GridSet, Set

__all__ = [
    "BAD",
    "DOMAIN",
    "Q1",
    "Q2",
    "QO",
    "ConeReachSet",
    "analytic_pre",
    "cone_directions",
    "find_witness",
    "grid_pre_sets",
    "grid_settings",
    "system",
]

BAD = Box([1.0, 1.0], [2.0, 2.0])
#: Figure window (both sets extend to −∞; the window shows the part near Bad).
DOMAIN = ((-4.0, 3.0), (-4.0, 3.0))
Q1 = frozenset({"q1"})
Q2 = frozenset({"q2"})
QO = frozenset({"q1", "q2"})
A = {"q1": np.array([2.0, 1.0]), "q2": np.array([1.0, 2.0])}
DIAG = np.array([1.0, 1.0])
VARIANTS = ("eq5", "eq6")
READINGS = ("control", "uncontrolled")


def _check(variant: str, u_min: float, reading: str) -> float:
    if variant not in VARIANTS:
        raise field_error(ConfigError, "variant", f"must be one of {list(VARIANTS)}", variant)
    if reading not in READINGS:
        raise field_error(ConfigError, "reading", f"must be one of {list(READINGS)}", reading)
    if not (isinstance(u_min, int | float) and 0.0 <= u_min <= 1.0):
        raise field_error(ConfigError, "u_min", "must be a float in [0, 1]", u_min)
    return 1.0 if variant == "eq6" else 0.0


def system(variant: str = "eq5", u_min: float = 0.05, reading: str = "control") -> HiddenModeSystem:
    """The HMHS of eq. (5) or eq. (6) with ``u ∈ [u_min, 1]``.

    ``reading="control"``: ``u`` is the control (1-D), ``d`` the disturbance (``[0, 0]`` for
    eq. (5), ``[0, 1]`` for eq. (6)). ``reading="uncontrolled"``: the control set is the dummy
    ``[0, 0]`` (no effect) and the disturbance is ``(s, d)`` with the speed ``s ∈ [u_min, 1]``.
    """
    d_max = _check(variant, u_min, reading)

    def make(a: np.ndarray):
        if reading == "control":

            def field(x, u, d):
                return np.asarray(u)[..., :1] * a + np.asarray(d)[..., :1] * DIAG + 0.0 * np.asarray(x)
        else:

            def field(x, u, d):
                d = np.asarray(d)
                return d[..., :1] * a + d[..., 1:2] * DIAG + 0.0 * np.asarray(x)

        return field

    if reading == "control":
        control, dist = Box([u_min], [1.0]), Box([0.0], [d_max])
    else:
        control, dist = Box([0.0], [0.0]), Box([u_min, 0.0], [1.0, d_max])
    return HiddenModeSystem(
        modes=["q1", "q2"],
        events=[],
        transitions={},
        dynamics={q: make(a) for q, a in A.items()},
        state_dim=2,
        control_set=control,
        disturbance_set=dist,
        unsafe=BAD,
        initial_modes=["q1", "q2"],
        state_names=["x1", "x2"],
    )


def cone_directions(
    modes: Iterable[str], variant: str = "eq5", u_min: float = 0.05, reading: str = "control"
) -> tuple[np.ndarray, np.ndarray]:
    """The two generators of the direction cone the adversary can hold for ever (module doc)."""
    d_max = _check(variant, u_min, reading)
    key = frozenset(modes)
    if key == QO:
        return A["q1"].copy(), A["q2"].copy()
    if key not in (Q1, Q2):
        raise field_error(ConfigError, "modes", "must be {q1}, {q2} or {q1, q2}", sorted(key))
    (q,) = key
    a = A[q]
    if reading == "control" or d_max == 0.0:
        far = a + d_max * DIAG  # the controller holds u = 1; eq. (5): a ray
    elif u_min == 0.0:
        far = DIAG.copy()  # speed 0 allowed: the direction (1, 1) itself
    else:
        far = u_min * a + d_max * DIAG
    return a.copy(), far


class ConeReachSet(Set):
    """``{x : (box − x) ∩ cone(g1, g2) ≠ ∅}``: points whose forward cone meets a box.

    Exact for a closed box and a closed convex cone in the plane: the two convex sets meet iff a
    corner of the box lies in the cone or one of the two boundary rays meets the box.
    """

    def __init__(self, box: Box, g1: Any, g2: Any) -> None:
        self.box = box
        self.g1 = np.asarray(g1, dtype=float)
        self.g2 = np.asarray(g2, dtype=float)
        if box.dim != 2 or self.g1.shape != (2,) or self.g2.shape != (2,):
            raise field_error(StateError, "ConeReachSet", "is planar: a 2-D box and two 2-D generators")

    @property
    def dim(self) -> int:
        return 2

    def _ray_hits(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        lo, hi = self.box.lower - x, self.box.upper - x  # ray s g, s >= 0, meets [lo, hi]
        s_lo = np.zeros(x.shape[:-1])
        s_hi = np.full(x.shape[:-1], np.inf)
        for a in range(2):
            if g[a] == 0:
                ok = (lo[..., a] <= 0) & (hi[..., a] >= 0)
                s_hi = np.where(ok, s_hi, -1.0)
            else:
                t1, t2 = lo[..., a] / g[a], hi[..., a] / g[a]
                s_lo = np.maximum(s_lo, np.minimum(t1, t2))
                s_hi = np.minimum(s_hi, np.maximum(t1, t2))
        return s_lo <= s_hi

    def contains(self, points: Any) -> np.ndarray:
        x = np.asarray(points, dtype=float)
        if x.shape[-1:] != (2,) or not np.all(np.isfinite(x)):
            raise field_error(StateError, "points", "must be finite with shape (..., 2)", x.shape)
        hit = self._ray_hits(x, self.g1) | self._ray_hits(x, self.g2)
        m = np.column_stack([self.g1, self.g2])
        if abs(np.linalg.det(m)) > 0:
            inv = np.linalg.inv(m)
            for cx in (self.box.lower[0], self.box.upper[0]):
                for cy in (self.box.lower[1], self.box.upper[1]):
                    coef = (np.array([cx, cy]) - x) @ inv.T
                    hit |= np.all(coef >= 0, axis=-1)
        return np.asarray(hit)

    def __repr__(self) -> str:
        return f"ConeReachSet({self.box!r}, {self.g1.tolist()}, {self.g2.tolist()})"


def analytic_pre(
    modes: Iterable[str], variant: str = "eq5", u_min: float = 0.05, reading: str = "control"
) -> ConeReachSet:
    """``Pre(modes, Bad)`` of Example 3 in closed form (strips and wedges, module docstring)."""
    if reading == "control" and u_min == 0.0 and variant == "eq5":
        return ConeReachSet(BAD, np.zeros(2), np.zeros(2))  # the controller stops: Pre = Bad
    return ConeReachSet(BAD, *cone_directions(modes, variant, u_min, reading))


def grid_settings(
    shape: tuple[int, int] = (141, 141),
    dt: float = 7.0,
    substeps: int = 280,
    mixture: int = 48,
    controls: int = 2,
) -> Any:
    """Grid-Pre settings for Example 3 on ``DOMAIN`` (documented in docs/grid.md).

    One long step (``dt`` = 7 s takes every state of the window past ``x1 > 2`` or ``x2 > 2``
    under ``u = 1``), where states never come back to Bad (all velocities are >= 0): those
    half-planes are the declared safe states. ``f`` does not depend on ``x``: Lipschitz matrix 0,
    the enclosure is exact up to the box hull of each of the ``mixture`` pieces of the velocity
    set and of each tube substep.
    """
    from hmhs.pre.grid import GridPreSettings

    inf = np.inf
    up = np.nextafter(2.0, inf)
    grid = Grid([DOMAIN[0][0], DOMAIN[1][0]], [DOMAIN[0][1], DOMAIN[1][1]], shape)
    return GridPreSettings(
        grid=grid,
        dt=dt,
        control_samples=controls,
        substeps=substeps,
        enclosure="lipschitz",
        lipschitz=np.zeros((2, 2)),
        mixture_resolution=mixture,
        safe_states=(Box([up, -inf], [inf, inf]), Box([-inf, up], [inf, inf])),
    )


def grid_pre_sets(
    variant: str = "eq5",
    u_min: float = 0.05,
    reading: str = "control",
    settings: Any = None,
    node_level: bool = True,
) -> dict[frozenset[str], GridSet]:
    """Grid ``Pre(q1, Bad)``, ``Pre(q2, Bad)``, ``Pre(q̂o, Bad)`` (node-level by default)."""
    pairs = grid_pre_pairs(variant, u_min, reading, settings, node_level=node_level)
    return {key: (nodes if node_level else cells) for key, (cells, nodes) in pairs.items()}


def grid_pre_pairs(
    variant: str = "eq5",
    u_min: float = 0.05,
    reading: str = "control",
    settings: Any = None,
    node_level: bool = True,
) -> dict[frozenset[str], tuple[GridSet, GridSet | None]]:
    """Per estimate: (set-sound cells, node-level refinement or ``None``) of ``Pre(·, Bad)``.

    With both, :func:`hmhs.pre.grid.conservatism` says how much of each set hangs on the grid.

    Examples
    --------
    >>> from hmhs.examples import example3 as ex
    >>> pairs = ex.grid_pre_pairs(settings=ex.grid_settings(shape=(9, 9), substeps=9, mixture=4))
    >>> sorted(len(k) for k in pairs)
    [1, 1, 2]
    """
    from hmhs.pre.grid import GridPre

    settings = grid_settings() if settings is None else settings
    sys_ = system(variant, u_min, reading)
    op = GridPre(sys_, settings)
    out = {}
    for key in (Q1, Q2, QO):
        mixture = settings.mixture_resolution if key != QO else min(settings.mixture_resolution, 4)
        op_k = (
            op
            if mixture == settings.mixture_resolution
            else GridPre(sys_, _replace(settings, mixture_resolution=mixture))
        )
        cells = op_k(key, BAD)
        out[key] = (cells, op_k.node_level(key, BAD, cells=cells) if node_level else None)
    return out


def _replace(settings: Any, **kw: Any) -> Any:
    import dataclasses

    return dataclasses.replace(settings, **kw)


def find_witness(
    variant: str = "eq5",
    u_min: float = 0.05,
    reading: str = "control",
    grid: Grid | None = None,
    c_sets: tuple[Set, Set] | None = None,
) -> np.ndarray | None:
    """A node in ``Ĉ_q̂o = Pre(q̂o, Bad)`` but not in ``C_q̂o = Pre(q1, Bad) ∪ Pre(q2, Bad)``.

    ``Ĉ`` is the analytic wedge. ``C`` is analytic by default; pass grid sets as ``c_sets`` (over-
    approximations of the true ``Pre(q_i, Bad)``) to certify that the witness is outside the true
    ``C``. Returns the qualifying node nearest to the diagonal through Bad's centre and closest
    to Bad, or None when ``Ĉ = C`` on the grid.
    """
    grid = grid if grid is not None else grid_settings().grid
    nodes = grid.nodes().reshape(-1, 2)
    hat = analytic_pre(QO, variant, u_min, reading).contains(nodes)
    if c_sets is None:
        c_sets = (analytic_pre(Q1, variant, u_min, reading), analytic_pre(Q2, variant, u_min, reading))
    cc = c_sets[0].contains(nodes) | c_sets[1].contains(nodes)
    cand = nodes[hat & ~cc]
    if cand.shape[0] == 0:
        return None
    score = np.abs(cand[:, 0] - cand[:, 1]) * 10 + np.linalg.norm(cand - 1.5, axis=1)
    return cand[int(np.argmin(score))]
