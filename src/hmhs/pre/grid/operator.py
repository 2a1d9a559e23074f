"""The grid predecessor operator ``GridPre`` (Def. 17) over a frozen ``GridPreSettings``."""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from hmhs.errors import ConfigError, SetError, field_error
from hmhs.pre.grid.enclosures import Block, boxes_inside
from hmhs.pre.grid.flows import ModelFlows
from hmhs.pre.grid.kernels import (
    box_counts,
    node_kernel,
    pack_blocks,
    pad_stack,
    prefix_sum,
    sweep_kernel,
    tube_kernel,
)
from hmhs.pre.grid.settings import GridPreSettings
from hmhs.pre.grid.targets import GridCapture, absorbing_part, conservatism, split_target, target_cells
from hmhs.sets import Box, GridSet, Set


class GridEdgeWarning(UserWarning):
    """A grid capture set fills the grid, or touches a grid face that is not a state bound."""




class GridPre(ModelFlows):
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

    Attributes
    ----------
    settings : GridPreSettings
        The settings with every ``"auto"`` resolved (enclosure, hold horizon and substeps).
    hold_choice : dict
        How the hold horizon was chosen: ``horizon``, ``substeps``, ``reason`` and, for
        ``"auto"``, the probe's ``cap`` and latest ``settle`` time (docs/grid.md, "the default
        horizon").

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
        self._token = object()  # identifies this operator's results (GridCapture)
        if settings.enclosure == "auto":
            given_lip = settings.lipschitz is not None or settings.mixture_resolution > 1
            self.settings = dataclasses.replace(settings, enclosure="lipschitz" if given_lip else "monotone")
            if not given_lip:
                try:
                    self._probe()
                except ConfigError as exc:
                    if "cooperative" not in str(exc) or settings.hold_horizon not in (None, "auto"):
                        raise
                    self.settings = dataclasses.replace(settings, enclosure="lipschitz")
        self._probe()
        self._u_dep, self._w_dep = self._dependence()
        self._shift_axes = self._shift_invariant_axes() if self.settings.shift_invariance else frozenset()
        self.hold_choice: dict[str, Any] = {"horizon": self.settings.hold_horizon, "reason": "given"}
        if self.settings.hold_horizon == "auto" or self.settings.hold_substeps == "auto":
            self._resolve_hold()

    def tolerance_vector(self, modes: Iterable[str]) -> tuple[np.ndarray, np.ndarray]:
        """Inflation ``(successor, tube)`` per control sample and axis, each ``(nu, n)``.

        ``"auto"`` with the monotone enclosure: the node enclosures (successor and every tube
        box, at most 2048 nodes per block) are recomputed with twice the RK4 steps; twice the
        largest change per control sample and axis is used (an a-posteriori estimate of the
        integration error, also at the kinks of saturated fields, where RK4 is first order).
        """
        key = self.check_modes(modes)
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
        verts = self.vertices(key)
        tol_s, tol_t = np.zeros((nu, n)), np.zeros((nu, n))
        for bi, axes in enumerate(self.blocks):
            mesh = np.meshgrid(*[g.axes[a] for a in axes], indexing="ij")
            nodes = np.stack(mesh, axis=-1).reshape(-1, len(axes))
            cls = self._shift_classes(axes, nodes)
            if cls is not None:  # the flow commutes with the shifts: the same changes
                nodes = cls[0]
            # all nodes: the cells' flow is integrated in the same batch, for _enclose
            cells = () if nodes.shape[0] > 2048 else (g.spacing[list(axes)] / 2,)
            if nodes.shape[0] > 2048:
                nodes = nodes[np.linspace(0, nodes.shape[0] - 1, 2048).astype(int)]
            controls = self.controls if self._u_dep[bi] else self.controls[:1]
            bverts = verts if self._w_dep[bi] else verts[:1]
            runs = []
            for steps in (s.integration_steps, 2 * s.integration_steps):
                tubes: list[np.ndarray] = []
                succ = self.pass_monotone(
                    axes,
                    nodes,
                    np.zeros(len(axes)),
                    bverts,
                    lambda k, t, tubes=tubes: tubes.append(t),
                    controls,
                    steps,
                    prefetch=cells if steps == s.integration_steps else (),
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

    def windows(self, axes, boxes, tol=0.0):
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
        verts = self.vertices(modes)
        nu = self.controls.shape[0]
        tol_s_all, tol_t_all = self.tolerance_vector(modes)  # (nu, n) successor / tube inflation
        blo_all = np.stack([b.lower for b in boxes]).astype(float) if boxes else None
        bhi_all = np.stack([b.upper for b in boxes]).astype(float) if boxes else None
        psum = prefix_sum(mask) if mask is not None else None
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
                tol_b = tol_t_all[:, ax][None, :, None, :, None] * np.array([-1.0, 1.0])
                tube = tube + tol_b if np.any(tol_b) else tube
                if boxes:
                    lo = tube[..., 0][..., None, :]  # (nb, nu, P, 1, db)
                    hi = tube[..., 1][..., None, :]
                    bits.append(np.all((lo <= bhi_all[:, ax]) & (hi >= blo_all[:, ax]), axis=-1))
                if mask is not None:
                    _, lo_i, hi_i, outside = self.windows(axes, tube)
                    if single:
                        cnt = box_counts(psum, np.asarray(g.shape, dtype=np.int64), lo_i, hi_i)
                        mask_bad |= np.any((cnt > 0) & ~outside, axis=2)
                    else:
                        hi_i = np.where(outside[..., None], -1, hi_i)  # empty window
                        wins.append((lo_i, hi_i))

            bi = self.blocks.index(axes)
            controls = self.controls if self._u_dep[bi] else self.controls[:1]
            bverts = verts if self._w_dep[bi] else verts[:1]

            def widen(k, tube, on_tube=on_tube):  # a control-free block: same tube for every u
                on_tube(k, np.broadcast_to(tube, (tube.shape[0], nu) + tube.shape[2:]))

            cb = on_tube if self._u_dep[bi] else widen
            if s.enclosure == "monotone":
                succ = self.pass_monotone(axes, nodes, r0, bverts, cb, controls)
            elif boxes and mask is None:

                def keep_bits(_, allk, bits=bits, nu=nu):
                    bits.append(np.broadcast_to(allk, (allk.shape[0], nu) + allk.shape[2:]))

                tol_t = tol_t_all[: controls.shape[0], ax][None, :, None, :]
                succ = self.pass_lipschitz(
                    axes, nodes, r0, bverts, keep_bits, controls, (blo_all[:, ax], bhi_all[:, ax], tol_t)
                )
            else:
                succ = self.pass_lipschitz(axes, nodes, r0, bverts, cb, controls)
            succ = np.broadcast_to(succ, (succ.shape[0], nu) + succ.shape[2:])
            tol_succ = tol_s_all[:, ax][None, :, None, :]
            beyond, s_lo, s_hi, _ = self.windows(axes, succ, tol_succ)
            if s.safe_states:
                sb_lo, sb_hi = self.axis_bounds(axes)
                infl = np.clip(
                    succ + tol_succ[..., None] * np.array([-1.0, 1.0]), sb_lo[:, None], sb_hi[:, None]
                )
                safe_in = np.stack(
                    [
                        boxes_inside(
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
            blk = Block(axes, shape, nodes, succ.shape[2], succ, beyond, s_lo, s_hi, safe_in)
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
        self, blocks: list[Block], nbox: int, use_mask: bool, mask: np.ndarray | None
    ) -> np.ndarray:
        """(N, nu) bool: some piece combination's tube may meet the target during the step."""
        g = self.settings.grid
        nu = self.controls.shape[0]
        packs = pack_blocks(blocks)
        out = np.zeros((g.size, nu), dtype=np.bool_)
        if nbox:
            bits = pad_stack([b.box_bits for b in blocks])
        else:
            bits = np.zeros((len(blocks), 1, 1, 1, 0, 1), dtype=np.uint64)
        multi_mask = use_mask and len(blocks) > 1
        if multi_mask:
            w_lo = pad_stack([b.win_lo for b in blocks])
            w_hi = pad_stack([b.win_hi for b in blocks])
            psum = prefix_sum(mask)
        else:
            w_lo = w_hi = np.zeros((len(blocks), 1, 1, 1, 1, 1), dtype=np.int32)
            psum = np.zeros(1, dtype=np.int64)
        shape = np.asarray(g.shape, dtype=np.int64)
        geo = (shape, packs["axes"], packs["ndim"], packs["bshape"], packs["npieces"])
        tube_kernel(geo, (bits, nbox, multi_mask, psum, w_lo, w_hi), out)
        if use_mask and len(blocks) == 1:
            out |= blocks[0].mask_bad
        return out

    def _kernel_pack(self, blocks: list[Block]) -> tuple:
        packs = pack_blocks(blocks)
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
        boxes, mask = split_target(target, g, self._token, modes)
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
        For one box (``N = 1``, a supervisor's state) the integration stops once every control is
        certified or has met the target (the same answer, computed substep by substep); the
        flows of several boxes (grid nodes) cover the whole horizon and are memoised.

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
        if nodes.shape[0] == 1:  # a measured state (supervisor): not memoised, may stop early
            return self._hold_point(modes, nodes, r0, controls, boxes, mask)
        tube, inv_box, invariant = self._hold_flow(modes, nodes, r0, controls)
        hit_tube = self._box_hits(tube, boxes, mask)  # (S, N, nu)
        ok = invariant & ~self._box_hits(inv_box, boxes, mask)  # (S, N, nu)
        clear = np.logical_and.accumulate(~hit_tube, axis=0)
        return np.any(ok & clear, axis=0)

    def _hold_point(self, modes, nodes, r0, controls, boxes, mask) -> np.ndarray:
        """:meth:`hold_certificate` substep by substep, stopped once every pair is decided.

        A (node, control) pair is decided once certified or once a tube box met the target
        (later substeps can no longer certify it). Substep ``k`` depends only on substeps
        ``0..k`` of the two integrations (its error estimate compares their corners at the ends
        of ``k - 1`` and ``k``), so this is :meth:`_hold_flow_core` computed one substep at a
        time: the same numbers, hence the same result. Saves the rest of the horizon, which
        dominates a supervisor's decision (one certificate per refused input).
        """
        s = self.settings
        axes = tuple(range(s.grid.dim))
        verts = self.vertices(modes)
        plan = self._envelope_plan(verts)
        S, T = s.hold_substeps, float(s.hold_horizon)
        sb_lo, sb_hi = self.axis_bounds(axes)
        psum = prefix_sum(mask) if mask is not None else None
        runs = [
            self._substeps(axes, nodes, r0, verts, controls, steps, T, S)
            for steps in (s.integration_steps, 2 * s.integration_steps)
        ]
        certified = np.zeros((nodes.shape[0], controls.shape[0]), dtype=bool)
        clear = np.ones_like(certified)
        e_start = None
        for (_, _, c1), (_, tube, c2) in zip(*runs, strict=True):
            err, e_end = self._hold_errors(c1, c2)
            e_start = np.zeros_like(e_end) if e_start is None else e_start
            tube, lo, hi = self._hold_bounds(tube[:, :, 0], c2, err, e_start, e_end, sb_lo, sb_hi)
            env = self._envelope(axes, verts, controls, np.stack([lo, hi]), plan)
            invariant = (np.all(env[0] >= 0, axis=-1) & np.all(env[1] <= 0, axis=-1)).T  # (N, nu)
            inv_box = np.moveaxis(np.stack([lo, hi], axis=-1), 0, 1)  # (N, nu, n, 2)
            clear &= ~self._box_hits(tube, boxes, mask, psum)
            certified |= invariant & ~self._box_hits(inv_box, boxes, mask, psum) & clear
            if np.all(certified | ~clear):
                break
            e_start = e_end
        return certified

    def _hold_flow(self, modes, nodes, r0, controls):
        """Target-independent part of :meth:`hold_certificate` (memoised for grid nodes)."""
        key = (modes, nodes.tobytes(), r0.tobytes(), controls.tobytes())
        cache = self.__dict__.setdefault("_hold_cache", {})
        if key in cache:
            return cache[key]
        cls = self._shift_classes(tuple(range(nodes.shape[1])), nodes)
        if cls is None:
            out = self._hold_flow_core(modes, nodes, r0, controls)
        else:  # shift-invariant axes: one flow per class, boxes moved to every node
            red, inverse, shift = cls
            tube, inv_box, invariant = self._hold_flow_core(modes, red, r0, controls)
            out = (
                self._shifted(tube, inverse, shift, 1),
                self._shifted(inv_box, inverse, shift, 1),
                invariant[:, inverse],
            )
        if nodes.shape[0] > 1:  # grid passes are reused by Alg. 1; single states are not
            cache[key] = out
        return out

    def _hold_flow_core(self, modes, nodes, r0, controls):
        s = self.settings
        g = s.grid
        axes = tuple(range(g.dim))
        verts = self.vertices(modes)
        S, T = s.hold_substeps, float(s.hold_horizon)
        sb_lo, sb_hi = self.axis_bounds(axes)
        runs = []
        for steps in (s.integration_steps, 2 * s.integration_steps):
            corners: list[np.ndarray] = []
            tubes: list[np.ndarray] = []
            self.pass_monotone(
                axes, nodes, r0, verts, lambda k, t, tubes=tubes: tubes.append(t[:, :, 0]), controls,
                steps=steps, horizon=T, substeps=S,
                on_corners=lambda k, x, corners=corners: corners.append(x.copy()),
            )
            runs.append((np.stack(corners), np.stack(tubes)))  # (S, 2, nu, N, n), (S, N, nu, n, 2)
        (c1, _), (c2, tube) = runs
        err, e_end = self._hold_errors(c1, c2)  # (S, 2, nu, N, n), (S, nu, N, n)
        e_start = np.concatenate([np.zeros_like(e_end[:1]), e_end[:-1]])
        tube, lo, hi = self._hold_bounds(tube, c2, err, e_start, e_end, sb_lo, sb_hi)
        nu, N = controls.shape[0], nodes.shape[0]
        pair = np.stack([lo, hi]).transpose(0, 2, 1, 3, 4).reshape(2, nu, S * N, g.dim)
        env = self._envelope(axes, verts, controls, pair).reshape(2, nu, S, N, g.dim)
        invariant = np.all(env[0] >= 0, axis=-1) & np.all(env[1] <= 0, axis=-1)  # (nu, S, N)
        inv_box = np.moveaxis(np.stack([lo, hi], axis=-1), 1, 2)  # (S, N, nu, n, 2)
        return tube, inv_box, np.moveaxis(invariant, 0, 2)

    def _hold_errors(self, c1: np.ndarray, c2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integration-error estimate of the hold flow's corners ``(..., 2, nu, N, n)`` (single and
        doubled RK4 steps; or the numeric ``tolerance``), and its larger end per corner pair."""
        tol = self.settings.tolerance
        err = 2.0 * np.abs(c2 - c1) if tol == "auto" else np.full(c2.shape, float(tol))
        return err, np.maximum(err[..., 0, :, :, :], err[..., 1, :, :, :])

    @staticmethod
    def _hold_bounds(tube, c2, err, e_start, e_end, sb_lo, sb_hi):
        """Tube boxes ``(..., N, nu, n, 2)`` inflated by the larger error of their two ends, and
        the inflated corners ``lo, hi`` ``(..., nu, N, n)``, clipped to the state bounds: one
        formula for the whole horizon at once (grid nodes) and substep by substep (a state)."""
        e_tube = np.moveaxis(np.maximum(e_start, e_end), -3, -2)[..., None]  # (..., N, nu, n, 1)
        tube = np.clip(tube + e_tube * np.array([-1.0, 1.0]), sb_lo[:, None], sb_hi[:, None])
        lo = np.clip(c2[..., 0, :, :, :] - err[..., 0, :, :, :], sb_lo, sb_hi)
        hi = np.clip(c2[..., 1, :, :, :] + err[..., 1, :, :, :], sb_lo, sb_hi)
        return tube, lo, hi

    def _box_hits(
        self, box: np.ndarray, boxes: list[Box], mask: np.ndarray | None, psum: np.ndarray | None = None
    ) -> np.ndarray:
        """Boxes ``(..., n, 2)`` that meet the target (Box parts exactly, grid parts by cells;
        ``psum``: the mask's :func:`prefix_sum` when the caller has it)."""
        g = self.settings.grid
        hit = np.zeros(box.shape[:-2], dtype=bool)
        for b in boxes:
            hit |= np.all((box[..., 0] <= b.upper) & (box[..., 1] >= b.lower), axis=-1)
        if mask is not None:
            _, lo_i, hi_i, outside = self.windows(tuple(range(g.dim)), box)
            psum = prefix_sum(mask) if psum is None else psum
            cnt = box_counts(psum, np.asarray(g.shape, dtype=np.int64), lo_i, hi_i)
            hit |= (cnt > 0) & ~outside
        return hit

    def _solve(self, modes: frozenset[str], target: Set) -> tuple[np.ndarray, dict[str, Any]]:
        g = self.settings.grid
        blocks, tube_bad = self._prepare(modes, target, point=False)
        captured = target_cells(target, g, self.settings.state_bounds).reshape(-1).copy()
        sweeps = sweep_kernel(self._kernel_pack(blocks), tube_bad, captured, self.settings.max_sweeps)
        if sweeps >= self.settings.max_sweeps:
            raise field_error(
                ConfigError, "max_sweeps", "the grid fixed point was not reached within max_sweeps", sweeps
            )
        return captured, {"sweeps": int(sweeps), "exits": self._exits(blocks, tube_bad)}

    def _exits(self, blocks: list[Block], status: np.ndarray) -> np.ndarray:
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
        key = self.check_modes(modes)
        g = self.settings.grid
        absorbing = absorbing_part(target, self._token, key)
        if absorbing is not None:
            # Pre(q̂, T ∪ G) = G for an own G = Pre(q̂' ⊇ q̂, T_G ⊇ T) (targets.absorbing_part):
            # no re-gridding of G's cells along the tubes, hence no drift (loops of Alg. 1)
            out = GridCapture(g, absorbing.mask, self._token, key, absorbing.tube_boxes, absorbing.tube_mask)
            out.stats = {"sweeps": 0}
            return out
        captured, stats = self._solve(key, target)
        captured = captured.reshape(g.shape)
        self._warn_edges(key, captured, target_cells(target, g, self.settings.state_bounds), stats["exits"])
        boxes, mask = split_target(target, g, self._token, key)
        out = GridCapture(g, captured, self._token, key, tuple(boxes), mask)
        out.stats = {"sweeps": stats["sweeps"]}
        return out

    def _warn_edges(
        self, modes: frozenset[str], captured: np.ndarray, target: np.ndarray, exits: np.ndarray
    ) -> None:
        """Warn when the result fills the grid or reaches a face beyond which states exist."""
        g = self.settings.grid
        label = "{" + ",".join(sorted(modes)) + "}"
        if captured.all() and not target.all():
            warnings.warn(
                f"Pre({label}, target) fills the grid: every cell is captured. Typical cause: the "
                "re-gridding drift of slow or resting states (no cell certified safe); "
                + (
                    "the hold certificate is off (hold_horizon=None): leave hold_horizon at 'auto' "
                    "or give a horizon (certifies 'hold a control for ever', e.g. brake and stay), "
                    if self.settings.hold_horizon is None
                    else f"the hold certificate (horizon {self.settings.hold_horizon:.3g} s) certified "
                    "no cell: try a longer hold_horizon, "
                )
                + "declare safe_states (exits), or check that some state can avoid the target",
                GridEdgeWarning,
                stacklevel=3,
            )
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
        key = self.check_modes(modes)
        g = self.settings.grid
        if cells is None:
            captured = self._solve(key, target)[0]
        else:
            if not isinstance(cells, GridSet) or cells.grid != g:
                raise field_error(SetError, "cells", "must be a GridSet on the settings grid", cells)
            captured = np.asarray(cells.mask, dtype=bool).reshape(-1).copy()
        blocks, tube_bad = self._prepare(key, target, point=True)
        out = np.zeros(g.size, dtype=np.bool_)
        node_kernel(self._kernel_pack(blocks), tube_bad, captured, out)
        return GridSet(g, out.reshape(g.shape))

    def conservatism(self, modes: Iterable[str], target: Set, cells: GridSet | None = None) -> dict[str, Any]:
        """How conservative ``Pre(modes, target)`` may be: :func:`~hmhs.pre.grid.conservatism`.

        Computes the cells (when not given) and their node-level refinement, and adds the hold
        horizon in use (``hold_horizon``; ``None``: no hold certificate, so states near rest
        may drift into the set, see docs/grid.md) to the counts.

        Examples
        --------
        >>> import numpy as np
        >>> from hmhs.model import HiddenModeSystem
        >>> from hmhs.pre.grid import GridPre, GridPreSettings
        >>> from hmhs.sets import Box, Grid
        >>> def f(x, u, d):  # a cart braking before x = 3
        ...     return np.stack(np.broadcast_arrays(x[..., 1], np.where(x[..., 1] > 0, u[..., 0], 0.0)), -1)
        >>> sys_ = HiddenModeSystem(["m"], [], {}, {"m": f}, 2, Box([-1.0], [1.0]),
        ...                         Box([0.0], [0.0]), Box([3.0, -np.inf], [np.inf, np.inf]))
        >>> st = GridPreSettings(Grid([0.0, 0.0], [4.0, 2.0], (9, 5)), dt=1.0,
        ...                      state_bounds=Box([-np.inf, 0.0], [np.inf, 2.0]))
        >>> sorted(GridPre(sys_, st).conservatism({"m"}, sys_.unsafe))
        ['band', 'band_share', 'captured', 'freed', 'freed_share', 'hold_horizon']
        """
        key = self.check_modes(modes)
        g = self.settings.grid
        if cells is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", GridEdgeWarning)  # the caller asked for counts
                cells = self(key, target)
        nodes = self.node_level(key, target, cells=cells)
        out = conservatism(cells, nodes, target_cells(target, g, self.settings.state_bounds))
        out["hold_horizon"] = self.settings.hold_horizon
        return out

    def with_step(self, dt: float, substeps: int | None = None) -> GridPre:
        """The same operator with another step ``dt`` (e.g. a supervisor's sampling period)."""
        settings = dataclasses.replace(self.settings, dt=dt, substeps=substeps or self.settings.substeps)
        return GridPre(self.system, settings)




def grid_pre_operator(system: Any, settings: GridPreSettings) -> Callable[[frozenset[str], Set], GridSet]:
    """A ``pre(modes, target) -> GridSet`` callable for :func:`hmhs.capture.capture_sets`."""
    return GridPre(system, settings)


def grid_pre(
    system: Any, modes: Iterable[str], target: Set, settings: GridPreSettings, node_level: bool = False
) -> GridSet:
    """``Pre(modes, target)`` on the grid (set-sound; ``node_level=True``: node-sound, tighter)."""
    op = GridPre(system, settings)
    return op.node_level(modes, target) if node_level else op(modes, target)
