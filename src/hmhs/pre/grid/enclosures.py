"""Enclosure helpers of the grid Pre: Freudenthal-Kuhn cover of ``conv(V)``, closed-form tube hits."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


def kuhn_simplices(m: int, k: int) -> np.ndarray:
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
class Block:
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


def lipschitz_box_bits(c_lo, c_hi, plo, phi, blo, bhi, tau, K) -> np.ndarray:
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


def boxes_inside(lo: np.ndarray, hi: np.ndarray, s_lo: np.ndarray, s_hi: np.ndarray) -> np.ndarray:
    """Boxes ``[lo, hi]`` (..., db) inside the closed box ``[s_lo, s_hi]``."""
    return np.all((lo >= s_lo) & (hi <= s_hi), axis=-1)
