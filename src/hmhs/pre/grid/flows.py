"""The enclosures a grid operator integrates (Def. 17): Kamke envelopes of the vector field over
the disturbance vertices, the monotone (cooperative) and the Lipschitz tube of one step.

``ModelFlows`` is a base class of :class:`hmhs.pre.grid.operator.GridPre` (on top of
:class:`hmhs.pre.grid.probes.ModelProbes`); ``pass_monotone`` and ``pass_lipschitz`` are public
for ``hmhs.supervisor.grid``, which evaluates them at single states.
"""

from __future__ import annotations

import numpy as np

from hmhs.errors import ConfigError, field_error
from hmhs.pre.grid.enclosures import kuhn_simplices, lipschitz_box_bits
from hmhs.pre.grid.probes import ModelProbes


class ModelFlows(ModelProbes):
    """The one-step enclosures of a grid operator (the base of ``GridPre``, which sets
    ``system``, ``settings``, ``blocks`` and ``controls``)."""

    # -- enclosures ---------------------------------------------------------------------------

    @staticmethod
    def _envelope_plan(verts) -> tuple[list[tuple[str, np.ndarray]], dict]:
        """``verts`` grouped by mode, ``(mode, vertices (1, 1, nd, 1, dd))``, and an empty memo
        of :meth:`_field`: what :meth:`_envelope` prepares, kept by a loop over one controls array."""
        groups = [
            (q, np.stack([d for qq, d in verts if qq == q])[None, None, :, None, :])
            for q in sorted({q for q, _ in verts})
        ]
        return groups, {}

    def _envelope(self, axes, verts, controls, x_pair: np.ndarray, plan=None) -> np.ndarray:
        """Kamke envelopes: ``[min_w f(x_lo, w), max_w f(x_hi, w)]`` on the block, (2, nu, nb, db).

        ``plan`` (:meth:`_envelope_plan` of ``verts``, for this ``controls``) saves the
        preparation in the integrators' loops.
        """
        x = self._embed(axes, x_pair)[:, :, None]  # (2, nu, 1, nb, n)
        u = controls[None, :, None, None, :]
        part = None if tuple(axes) == tuple(range(x.shape[-1])) else list(axes)  # None: every axis
        lo = hi = None
        groups, memo = self._envelope_plan(verts) if plan is None else plan
        for q, ds in groups:
            f = self._field(q, x, u, ds, memo)  # (2, nu, nd, nb, n)
            f = f if part is None else f[..., part]  # (2, nu, nd, nb, db)
            flo, fhi = f[0].min(axis=1), f[1].max(axis=1)
            lo = flo if lo is None else np.minimum(lo, flo)
            hi = fhi if hi is None else np.maximum(hi, fhi)
        return np.stack([lo, hi])

    def pass_monotone(
        self, axes, nodes, r0, verts, on_tube, controls, steps=None, horizon=None, substeps=None,
        on_corners=None, prefetch=(),
    ):
        """Monotone (Kamke) enclosure, RK4 over the step; calls ``on_tube(k, boxes)``.

        ``horizon``/``substeps`` override ``dt``/``substeps`` (the hold certificate integrates
        over its own horizon); ``on_corners(k, x)`` receives the corners ``(2, nu, nb, db)`` at
        the end of substep ``k``. Along shift-invariant axes the flow is integrated once per
        class of nodes and the boxes are moved to every node (:meth:`_shift_classes`); flows
        of several nodes are memoised (Alg. 1 and the node refinement reuse them), and
        ``prefetch`` names further half-widths ``r0`` to integrate in the same batch for later.
        """
        if on_corners is not None:
            return self._integrate(
                axes, nodes, r0, verts, on_tube, controls, steps, horizon, substeps, on_corners
            )
        cls = self._shift_classes(axes, nodes)
        red = nodes if cls is None else cls[0]
        tubes, succ = self._flows(axes, red, [r0, *prefetch], verts, controls, steps, horizon, substeps)[0]
        if cls is not None:  # shift-invariant axes: move the boxes of the classes to every node
            _, inverse, shift = cls
            for k, t in enumerate(tubes):
                on_tube(k, self._shifted(t, inverse, shift, 0))
            return self._shifted(succ, inverse, shift, 0)
        for k, t in enumerate(tubes):
            on_tube(k, t)
        return succ

    def _flows(self, axes, nodes, r0s, verts, controls, steps, horizon, substeps):
        """``(tubes, successor)`` of the monotone enclosure for each half-width in ``r0s``.

        The missing ones are integrated in one batch (rows are independent: the same numbers as
        one by one) and memoised when there is more than one node and they are small.
        """
        s = self.settings
        K = substeps or s.substeps
        cache = self.__dict__.setdefault("_flow_cache", {})
        base = (
            tuple(axes), nodes.tobytes(), tuple((q, d.tobytes()) for q, d in verts), controls.tobytes(),
            steps or s.integration_steps, horizon or s.dt, K,
        )
        r0s = [np.broadcast_to(np.asarray(r, dtype=float), (len(axes),)) for r in r0s]
        keys = [base + (r.tobytes(),) for r in r0s]
        todo = [i for i, k in enumerate(keys) if k not in cache]
        todo = [i for j, i in enumerate(todo) if keys[i] not in [keys[t] for t in todo[:j]]]
        out = {}
        if todo:
            nb = nodes.shape[0]
            rows = np.concatenate([nodes] * len(todo))
            r0_rows = np.concatenate([np.broadcast_to(r0s[i], nodes.shape) for i in todo])
            tubes: list[np.ndarray] = []
            succ = self._integrate(
                axes, rows, r0_rows, verts, lambda k, t: tubes.append(t), controls, steps, horizon, substeps
            )
            small = nb > 1 and succ.size * (K + 1) * len(todo) < 8_000_000
            for j, i in enumerate(todo):
                part = slice(j * nb, (j + 1) * nb)
                res = ([t[part] for t in tubes], succ[part])
                out[keys[i]] = res
                if small:
                    cache[keys[i]] = res
        return [out[k] if k in out else cache[k] for k in keys]

    def _integrate(
        self, axes, nodes, r0, verts, on_tube, controls, steps=None, horizon=None, substeps=None,
        on_corners=None,
    ):
        """The monotone enclosure of the boxes ``nodes ± r0`` (``r0`` per node or shared)."""
        x = None
        for k, box, x in self._substeps(axes, nodes, r0, verts, controls, steps, horizon, substeps):
            on_tube(k, box)
            if on_corners is not None:
                on_corners(k, x)
        succ = np.stack([x[0], x[1]], axis=-1)  # (nu, nb, db, 2)
        return np.moveaxis(succ, 0, 1)[:, :, None]

    def _substeps(self, axes, nodes, r0, verts, controls, steps=None, horizon=None, substeps=None):
        """Generator of :meth:`_integrate`: ``(k, tube box (nb, nu, 1, db, 2), corners (2, nu,
        nb, db))`` at the end of each substep ``k``, so that a caller may stop early."""
        s = self.settings
        K, M = substeps or s.substeps, steps or s.integration_steps
        hs = (horizon or s.dt) / (K * M)
        sb_lo, sb_hi = self.axis_bounds(axes)
        nu = controls.shape[0]
        x = np.stack([np.clip(nodes - r0, sb_lo, sb_hi), np.clip(nodes + r0, sb_lo, sb_hi)])
        x = np.broadcast_to(x[:, None], (2, nu) + nodes.shape).copy()  # (2, nu, nb, db)
        plan = self._envelope_plan(verts)
        g0 = self._envelope(axes, verts, controls, x, plan)
        for k in range(K):
            t_lo, t_hi = x[0].copy(), x[1].copy()
            for _ in range(M):
                # stages clipped to the invariant box: f is not meant to be used beyond it
                k1 = g0
                k2 = self._envelope(axes, verts, controls, np.clip(x + 0.5 * hs * k1, sb_lo, sb_hi), plan)
                k3 = self._envelope(axes, verts, controls, np.clip(x + 0.5 * hs * k2, sb_lo, sb_hi), plan)
                k4 = self._envelope(axes, verts, controls, np.clip(x + hs * k3, sb_lo, sb_hi), plan)
                xn = np.clip(x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4), sb_lo, sb_hi)
                g1 = self._envelope(axes, verts, controls, xn, plan)
                # tent bound: excursion beyond the endpoints with derivative in [a, b] (samples)
                a, b = np.minimum(k1, g1), np.maximum(k1, g1)
                span = np.where(b - a > 0, b - a, 1.0)
                exc = np.where((a < 0) & (b > 0), hs * b * (-a) / span, 0.0)
                t_lo = np.minimum(t_lo, np.minimum(x[0], xn[0]) - exc[0])
                t_hi = np.maximum(t_hi, np.maximum(x[1], xn[1]) + exc[1])
                x, g0 = xn, g1
            box = np.stack([np.clip(t_lo, sb_lo, sb_hi), np.clip(t_hi, sb_lo, sb_hi)], axis=-1)
            yield k, np.moveaxis(box, 0, 1)[:, :, None], x  # (nb, nu, 1, db, 2)

    def pass_lipschitz(self, axes, nodes, r0, verts, on_tube, controls, box_bounds=None):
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
        sb_lo, sb_hi = self.axis_bounds(axes)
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
            on_tube(None, lipschitz_box_bits(c_lo - tol_t, c_hi + tol_t, plo, phi, blo, bhi, s.dt / K, K))
            return np.stack([clip(c_lo + s.dt * plo), clip(c_hi + s.dt * phi)], axis=-1)
        t = np.linspace(0.0, s.dt, K + 1)
        for j in range(K):
            lo = c_lo + np.minimum(t[j] * plo, t[j + 1] * plo)
            hi = c_hi + np.maximum(t[j] * phi, t[j + 1] * phi)
            on_tube(j, np.stack([clip(lo), clip(hi)], axis=-1))
        return np.stack([clip(c_lo + s.dt * plo), clip(c_hi + s.dt * phi)], axis=-1)

    def _kuhn(self, m: int, k: int) -> np.ndarray:
        cache = self.__dict__.setdefault("_kuhn_cache", {})
        if (m, k) not in cache:
            cache[(m, k)] = kuhn_simplices(m, k)
        return cache[(m, k)]
