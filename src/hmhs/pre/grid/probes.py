"""What the grid operator learns about the model before it solves (Def. 17): the vector field
at the disturbance vertices, structural probes (block decoupling, cooperativity, monotonicity
in ``d``, dependence on ``u`` and ``w``, shift invariance) and the model-derived hold horizon.

``ModelProbes`` is the base class of :class:`hmhs.pre.grid.flows.ModelFlows` and so of
:class:`hmhs.pre.grid.operator.GridPre`; its methods use
the operator's ``system``, ``settings``, ``blocks`` and ``controls``.
"""

from __future__ import annotations

import dataclasses
import itertools
import warnings
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, ModelError, field_error
from hmhs.pre.grid.settings import GridPreSettings


class ModelProbes:
    """Model access, structural probes and the hold horizon of a grid operator (the base of
    ``GridPre``, which sets ``system``, ``settings``, ``blocks``, ``controls``).

    ``vertices``, ``check_modes`` and ``axis_bounds`` (like ``GridPre.windows``,
    ``pass_monotone`` and ``pass_lipschitz``) are public for ``hmhs.supervisor.grid``, which
    evaluates the operator's enclosures at single states.
    """

    system: Any
    settings: GridPreSettings
    blocks: tuple
    controls: np.ndarray

    # -- model access -------------------------------------------------------------------------

    def vertices(self, modes: frozenset[str]) -> list[tuple[str, np.ndarray]]:
        """(mode, vertex of D_mode) pairs: the extreme disturbance/mode values of f̂ (Def. 10)."""
        out = []
        for q in sorted(modes):
            box = self.system.disturbance_for(q)
            axes = [sorted({float(lo), float(hi)}) for lo, hi in zip(box.lower, box.upper, strict=True)]
            out.extend((q, np.asarray(c, dtype=float)) for c in itertools.product(*axes))
        return out

    def check_modes(self, modes: Iterable[str]) -> frozenset[str]:
        """``modes`` (a name or names) as a frozenset, checked to be a non-empty subset of the
        system's modes (``ModelError`` naming ``modes`` otherwise)."""
        key = frozenset([modes] if isinstance(modes, str) else modes)
        if not key or not key <= set(self.system.modes):
            raise field_error(
                ModelError, "modes", f"must be a non-empty subset of {list(self.system.modes)}", sorted(key)
            )
        return key

    def _field(
        self, q: str, x: np.ndarray, u: np.ndarray, d: np.ndarray, memo: dict | None = None
    ) -> np.ndarray:
        """``f(x, q, u, d)`` on the broadcast of ``x``, ``u`` and ``d`` (float, ``(..., n)``).

        ``memo``: a dict the caller keeps while ``u`` and ``d`` of each mode stay the same (an
        integration); it holds their broadcasts per mode and shape of ``x``, which the RK4 loops
        would otherwise rebuild at every evaluation (the same arrays, so the same numbers).
        """
        key = (q, x.shape)
        if memo is not None and key in memo:
            shape, ub, db = memo[key]
        else:
            shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], d.shape[:-1])
            ub = np.broadcast_to(u, shape + u.shape[-1:])
            db = np.broadcast_to(d, shape + d.shape[-1:])
            if memo is not None:
                memo[key] = (shape, ub, db)
        xb = np.broadcast_to(x, shape + x.shape[-1:])
        f = self.system.vector_field(q, xb, ub, db)
        return (f if f.shape == xb.shape else np.broadcast_to(f, xb.shape)).astype(float)

    def axis_bounds(self, axes: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper state bounds on ``axes`` (``settings.state_bounds``; infinite without)."""
        sb = self.settings.state_bounds
        if sb is None:
            return np.full(len(axes), -np.inf), np.full(len(axes), np.inf)
        return (np.asarray(sb.lower, dtype=float)[list(axes)], np.asarray(sb.upper, dtype=float)[list(axes)])

    def _embed(self, axes: Sequence[int], xb: np.ndarray) -> np.ndarray:
        """Full states from block coordinates (other coordinates at a reference point)."""
        g = self.settings.grid
        if tuple(axes) == tuple(range(g.dim)) and xb.dtype == np.float64:
            return xb  # the block is the whole state (the integrators' hot loop: no copy)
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
        lo_b, hi_b = self.axis_bounds(range(n))
        x = np.clip(x, lo_b, hi_b)
        verts = self.vertices(frozenset(self.system.modes))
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
        verts = self.vertices(frozenset(self.system.modes))
        u_dep, w_dep = [], []
        for axes in self.blocks:
            mesh = np.meshgrid(*[g.axes[a] for a in axes], indexing="ij")
            lo_b, hi_b = self.axis_bounds(axes)
            nodes = np.clip(np.stack(mesh, axis=-1).reshape(-1, len(axes)), lo_b, hi_b)
            x = self._embed(axes, nodes)
            vals = np.stack(
                [np.stack([self._field(q, x, u, d)[:, list(axes)] for q, d in verts]) for u in self.controls]
            )  # (nu, nw, nb, db)
            u_dep.append(bool(np.any(vals != vals[:1])))
            w_dep.append(bool(np.any(vals != vals[:, :1])))
        return u_dep, w_dep

    def _shift_invariant_axes(self) -> frozenset[int]:
        """Axes ``a`` with ``f(x + s e_a, q, u, d) = f(x, q, u, d)`` for all ``s`` (probed).

        Probed for bit-identical values at random states (fixed seed) with ``x_a`` moved to
        every grid value of axis ``a`` and to random values beyond the grid, for every control
        sample and every mode, vertex and interior point of ``D`` (as the block decoupling is
        probed). Axes with a finite ``state_bounds`` face are excluded (the clipping is not
        shift invariant). Along such an axis the flow commutes with shifts, so an enclosure
        from ``node + s e_a`` is the enclosure from ``node`` shifted by ``s`` (used by
        :meth:`_pass_monotone` and :meth:`_hold_flow`).
        """
        g = self.settings.grid
        n = g.dim
        lo_b, hi_b = self.axis_bounds(range(n))
        rng = np.random.default_rng(54321)
        x = np.clip(g.lower + rng.random((16, n)) * (g.upper - g.lower), lo_b, hi_b)
        ds = []
        for q in self.system.modes:
            box = self.system.disturbance_for(q)
            mid = box.lower + rng.random(box.dim) * (box.upper - box.lower)
            ds.extend((q, d) for d in [mid] + [d for qq, d in self.vertices(frozenset([q])) if qq == q])
        out = []
        for a in range(n):
            if np.isfinite(lo_b[a]) or np.isfinite(hi_b[a]):
                continue
            span = g.upper[a] - g.lower[a]
            vals = np.concatenate([g.axes[a], g.lower[a] - span + 3 * span * rng.random(8)])
            y = np.repeat(x[:, None], vals.size, axis=1)  # (16, nv, n)
            y[..., a] = vals
            ok = True
            for u in self.controls:
                for q, d in ds:
                    f0 = self._field(q, x, u, d)[:, None]
                    f1 = self._field(q, y, u, d)
                    if not np.array_equal(np.broadcast_to(f0, f1.shape), f1):
                        ok = False
                        break
                if not ok:
                    break
            if ok:
                out.append(a)
        return frozenset(out)

    def _shift_classes(self, axes: Sequence[int], nodes: np.ndarray):
        """``(reduced nodes, inverse, shift)`` when nodes differ along shift-invariant axes, else None.

        ``nodes = reduced[inverse] + shift``; ``shift`` is zero off the invariant axes.
        """
        inv = [j for j, a in enumerate(axes) if a in self._shift_axes]
        if not inv or nodes.shape[0] < 2:
            return None
        shift = np.zeros_like(nodes)
        shift[:, inv] = nodes[:, inv]
        red, inverse = np.unique(nodes - shift, axis=0, return_inverse=True)
        if red.shape[0] == nodes.shape[0]:
            return None
        return red, inverse.reshape(-1), shift

    @staticmethod
    def _shifted(box: np.ndarray, inverse: np.ndarray, shift: np.ndarray, axis: int) -> np.ndarray:
        """Boxes ``(..., db, 2)`` of the reduced nodes (node axis ``axis``) moved to every node.

        The sum is rounded outward (one ulp) on the shifted axes, so the result contains the
        exact shift of the reduced box.
        """
        out = np.take(box, inverse, axis=axis)
        sh = shift.reshape(shift.shape[:1] + (1,) * (box.ndim - axis - 3) + shift.shape[1:] + (1,))
        moved = np.any(shift != 0, axis=0)
        out = out + sh
        if np.any(moved):
            lo, hi = out[..., moved, 0], out[..., moved, 1]
            out[..., moved, 0] = np.nextafter(lo, -np.inf)
            out[..., moved, 1] = np.nextafter(hi, np.inf)
        return out

    # -- the model-derived hold horizon ("auto") -------------------------------------------------

    def _hold_nodes(self) -> np.ndarray:
        """Grid nodes for the hold probes: one per shift class, at most 2048 (evenly spread)."""
        g = self.settings.grid
        nodes = g.nodes().reshape(-1, g.dim)
        cls = self._shift_classes(tuple(range(g.dim)), nodes)
        if cls is not None:  # the flow commutes with the shifts: the same rates and settle times
            nodes = cls[0]
        if nodes.shape[0] > 2048:
            nodes = nodes[np.linspace(0, nodes.shape[0] - 1, 2048).astype(int)]
        return nodes

    def _rates(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per axis: the largest rate ``|f_i|`` and the smallest *guaranteed* rate on the nodes.

        Over every control sample, mode and vertex of ``D`` (the Kamke envelopes
        ``[min_w f_i, max_w f_i]`` at the node, all modes). The guaranteed rate at a node is
        ``min_w |f_i|`` where the envelope does not contain 0 (the coordinate moves at least
        that fast whatever the adversary does); its smallest positive value per axis, or
        ``nan`` where no node has one.
        """
        g = self.settings.grid
        lo_b, hi_b = self.axis_bounds(range(g.dim))
        x = np.clip(nodes, lo_b, hi_b)
        nu = self.controls.shape[0]
        pair = np.broadcast_to(x, (2, nu) + x.shape)
        verts = self.vertices(frozenset(self.system.modes))
        env = self._envelope(tuple(range(g.dim)), verts, self.controls, pair)
        fastest = np.max(np.abs(env), axis=(0, 1, 2))
        definite = np.where(env[0] > 0, env[0], np.where(env[1] < 0, -env[1], np.nan))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-nan axis: no guaranteed motion
            slowest = np.nanmin(definite, axis=(0, 1))
        return fastest, slowest

    def _may_settle(self, nodes: np.ndarray) -> bool:
        """Whether some mode and control have a sub- and a super-equilibrium among the probe points.

        Probe points: the nodes and the cell corners ``node ± spacing/2`` (clipped to
        ``state_bounds``). An invariant box needs its lower corner a sub-equilibrium
        (``min_w f >= 0``) and its upper one a super-equilibrium (``max_w f <= 0``) for the
        held control, under every mode of the estimate, so under a single mode too; where no
        probe point is one (e.g. positions that keep growing at speeds ``>= vmin > 0``) the
        settle probe is skipped.
        """
        g = self.settings.grid
        lo_b, hi_b = self.axis_bounds(range(g.dim))
        pts = np.clip(np.concatenate([nodes, nodes - g.spacing / 2, nodes + g.spacing / 2]), lo_b, hi_b)
        nu = self.controls.shape[0]
        pair = np.broadcast_to(pts, (2, nu) + pts.shape)
        for q in self.system.modes:
            env = self._envelope(tuple(range(g.dim)), self.vertices(frozenset([q])), self.controls, pair)
            sub = np.all(env[0] >= 0, axis=-1).any(axis=1)  # (nu,)
            sup = np.all(env[1] <= 0, axis=-1).any(axis=1)
            if np.any(sub & sup):
                return True
        return False

    def _settle_time(self, modes: frozenset[str], nodes: np.ndarray, horizon: float, substeps: int) -> float:
        """Latest first time at which the hold enclosure of a cell becomes robustly invariant.

        The cells ``nodes ± spacing/2``, every control sample held over ``[0, horizon]`` in
        ``substeps`` substeps: the same Kamke enclosure and invariance test as
        :meth:`hold_certificate` (one RK4 step per substep, without the error inflation and
        the target). Per cell, the first substep end at which some control's enclosure is
        invariant; returns the largest over the cells that settle within ``horizon`` (``nan``
        when none does).
        """
        g = self.settings.grid
        axes = tuple(range(g.dim))
        verts = self.vertices(modes)
        nu = self.controls.shape[0]
        first = np.full((nu, nodes.shape[0]), np.inf)

        def on_corners(k, x):
            env = self._envelope(axes, verts, self.controls, x)
            inv = np.all(env[0] >= 0, axis=-1) & np.all(env[1] <= 0, axis=-1)
            first[inv & ~np.isfinite(first)] = (k + 1) * horizon / substeps

        self._integrate(
            axes, nodes, g.spacing / 2, verts, lambda k, t: None, self.controls,
            steps=1, horizon=horizon, substeps=substeps, on_corners=on_corners,
        )
        first = first.min(axis=0)  # the cell's earliest-settling control
        done = first[np.isfinite(first)]
        return float(done.max()) if done.size else float("nan")

    def _resolve_hold(self) -> None:
        """Resolve ``hold_horizon="auto"`` / ``hold_substeps="auto"`` (monotone enclosure only).

        Derivation. The hold certificate of a cell and control succeeds at the first substep
        end where the cell's Kamke enclosure is robustly invariant (and the tubes so far miss
        the target); any horizon is sound, a longer one certifies more at more cost. The
        horizon chosen lets every cell's *earliest-settling* control reach its settle time
        (the first substep end with an invariant enclosure; a control that brings the cell to
        rest later, e.g. a mild brake next to a hard one, is tested only up to the horizon).
        The settle times are measured, not guessed: the enclosure of every cell (one per shift
        class, at most 2048 evenly spread) is integrated with each control sample held, for the full mode
        set and each single mode, over a cap ``T_cap = 2 max_i span_i / r_i`` in 256
        substeps (one RK4 step each: the probe only places the horizon), where ``span_i``
        is the grid's extent along axis ``i`` (cells included, clipped to ``state_bounds``)
        and ``r_i`` the smallest guaranteed rate of axis ``i`` on the nodes (:meth:`_rates`):
        a coordinate that keeps moving at ``r_i`` or faster leaves the grid before ``T_cap /
        2``, so a box that has not settled by ``T_cap`` has a coordinate that moves slower
        than anywhere on the nodes, which the grid cannot resolve either. The horizon is
        ``1.25 ×`` the latest settle time (the cells near a settle time's substep boundary
        and the certificate's error inflation need a little more); ``None`` when no cell
        settles within ``T_cap`` (the certificate would certify nothing), or when no node or
        cell corner is both a possible lower and upper corner of an invariant box
        (:meth:`_may_settle`; then the probe is skipped). For the wall model
        this gives about ``1.25 vmax / a`` (the braking time from the top speed at the
        weakest guaranteed deceleration ``a``), for the intersection (speeds kept above
        ``vmin > 0``, positions never settle) ``None``.

        Substeps: ``ceil(T / (2 τ))`` between 8 and 128, ``τ = min_i h_i / max|f_i|`` (the
        shortest time a coordinate needs to cross one cell at the largest rate on the nodes),
        so a tube box spans at most about two cells (finer tubes cost more, in the supervisor's
        hold test from a point too; one-cell tubes gave the same sets on the wall).
        """
        s = self.settings
        g = s.grid
        horizon, substeps = s.hold_horizon, s.hold_substeps
        if s.enclosure != "monotone":
            if horizon == "auto":
                horizon = None
                self.hold_choice = {"horizon": None, "reason": "the certificate needs the monotone enclosure"}
            substeps = 100 if substeps == "auto" else substeps
            self.settings = dataclasses.replace(s, hold_horizon=horizon, hold_substeps=substeps)
            return
        nodes = self._hold_nodes()
        fastest, slowest = self._rates(nodes)
        lo_b, hi_b = self.axis_bounds(range(g.dim))
        span = np.minimum(g.upper + g.spacing / 2, hi_b) - np.maximum(g.lower - g.spacing / 2, lo_b)
        if horizon == "auto":
            with np.errstate(invalid="ignore", divide="ignore"):
                crossing = span / slowest
            crossing = crossing[np.isfinite(crossing)]
            cap = 2.0 * float(crossing.max()) if crossing.size else float("nan")
            settle = float("nan")
            may = bool(np.isfinite(cap) and cap > 0 and self._may_settle(nodes))
            if may:
                mode_sets = [frozenset(self.system.modes)] + [frozenset([q]) for q in self.system.modes]
                times = [self._settle_time(m, nodes, cap, 256) for m in dict.fromkeys(mode_sets)]
                times = [t for t in times if np.isfinite(t)]
                settle = max(times) if times else float("nan")
            horizon = 1.25 * settle if np.isfinite(settle) else None
            self.hold_choice = {
                "horizon": horizon,
                "cap": cap,
                "settle": settle,
                "reason": "1.25 x the latest settle time of a cell's earliest-settling control"
                if horizon is not None
                else "no cell's hold enclosure becomes invariant within the cap"
                if may
                else "no state can come to rest (no node or cell corner is an equilibrium corner)",
            }
        if substeps == "auto":
            with np.errstate(divide="ignore"):
                tau = float(np.min(g.spacing / fastest))
            substeps = 100 if horizon is None else int(np.clip(np.ceil(horizon / (2.0 * tau)), 8, 128))
        self.hold_choice["substeps"] = substeps
        self.settings = dataclasses.replace(s, hold_horizon=horizon, hold_substeps=substeps)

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
                for q, d in self.vertices(frozenset(self.system.modes)):
                    f = self._field(q, nodes, u, d).reshape(*g.shape, g.dim)
                    for j in range(g.dim):
                        df = np.abs(np.diff(f, axis=j)) / g.spacing[j]
                        lip[:, j] = np.maximum(lip[:, j], df.reshape(-1, g.dim).max(axis=0))
            self._lip = lip
        return self._lip
