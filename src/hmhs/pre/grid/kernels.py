"""Summed-area tables and numba kernels of the grid Pre (tube tests, fixed-point sweeps, node refinement).

Kernels take packed tuples (``pk`` = successor tables, ``geo``/``tgt`` = tube geometry and target) instead
of long positional argument lists."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmhs._jit import njit
from hmhs.pre.grid.enclosures import Block


def pad_stack(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Stack arrays of equal ndim into one, zero-padded to the largest extent of every axis."""
    shape = tuple(max(a.shape[i] for a in arrays) for i in range(arrays[0].ndim))
    out = np.zeros((len(arrays),) + shape, dtype=arrays[0].dtype)
    for i, a in enumerate(arrays):
        out[(i,) + tuple(slice(0, s) for s in a.shape)] = a
    return out


def pack_blocks(blocks: list[Block]) -> dict[str, np.ndarray]:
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
        "unsafe_exit": pad_stack([b.unsafe_exit for b in blocks]),
        "s_lo": pad_stack([b.s_lo for b in blocks]),
        "s_hi": pad_stack([b.s_hi for b in blocks]),
        "safe_in": pad_stack([b.safe_in for b in blocks]),
    }


def prefix_sum(mask: np.ndarray) -> np.ndarray:
    """Summed-area table of ``mask`` with a zero border, flattened (C order), shape+1 per axis."""
    ps = np.zeros(tuple(s + 1 for s in mask.shape), dtype=np.int64)
    ps[tuple(slice(1, None) for _ in mask.shape)] = mask
    for a in range(mask.ndim):
        ps = np.cumsum(ps, axis=a)
    return ps.reshape(-1)


def box_counts(psum: np.ndarray, shape: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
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
def tube_kernel(geo, tgt, out):
    """out[node, u]: for some piece combination and substep the product tube meets the target.

    ``geo`` = (shape, axes, ndim, bshape, npieces); ``tgt`` = (bits, nbox, use_mask, psum,
    w_lo, w_hi).

    Box targets: per block, bit k of ``bits`` says the block's tube box at substep k meets the
    box's projection; the product box meets the box iff every block's does (AND over blocks).
    Grid targets with several blocks: the product window at each substep, summed-area query.
    """
    shape, axes, ndim, bshape, npieces = geo
    bits, nbox, use_mask, psum, w_lo, w_hi = tgt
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
def _control_ok(iu, work, pk, captured):
    """Every successor piece combination ends in a safe state or in safe cells only.

    ``pk`` = (shape, axes, ndim, bshape, npieces, unsafe_exit, s_lo, s_hi, safe_in), the
    packed successor tables (:meth:`GridPre._kernel_pack`); ``work`` = (idx, bflat, combo,
    lo, hi), scratch arrays.
    """
    shape, axes, ndim, _, npieces, unsafe_exit, s_lo, s_hi, safe_in = pk
    _, bflat, combo, lo, hi = work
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
def _work(pk):
    shape, _, ndim = pk[0], pk[1], pk[2]
    n, nblk = shape.size, ndim.size
    return (
        np.zeros(n, dtype=np.int64),
        np.zeros(nblk, dtype=np.int64),
        np.zeros(nblk, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
    )


@njit(cache=True)
def sweep_kernel(pk, status, captured, max_sweeps):
    """Gauss-Seidel sweeps (alternating direction) until no cell changes; returns the count.

    In-place updates only ever add cells justified by cells already captured, so they stay
    below the least fixed point and stop exactly on it (monotone operator, finite lattice).
    """
    work = _work(pk)
    N = captured.shape[0]
    sweeps = 0
    changed = True
    while changed and sweeps < max_sweeps:
        changed = False
        for step in range(N):
            flat = step if sweeps % 2 == 0 else N - 1 - step
            if captured[flat]:
                continue
            if not _some_control_safe(flat, work, pk, status, captured):
                captured[flat] = True
                changed = True
        sweeps += 1
    return sweeps


@njit(cache=True)
def _some_control_safe(flat, work, pk, status, captured):
    """True iff some control sample keeps cell/node ``flat`` out of the captured cells for a step.

    ``status[flat, u]``: 0 = test the successor, 1 = the tube may meet the target, 2 = the hold
    certificate proves the sample safe for ever.
    """
    shape, axes, ndim, bshape = pk[0], pk[1], pk[2], pk[3]
    idx, bflat = work[0], work[1]
    _unravel(flat, shape, idx)
    for b in range(ndim.size):
        bflat[b] = _block_flat(idx, axes, ndim, bshape, b)
    for iu in range(status.shape[1]):
        st = status[flat, iu]
        if st == 1:
            continue
        if st == 2:
            return True
        if _control_ok(iu, work, pk, captured):
            return True
    return False


@njit(cache=True)
def node_kernel(pk, status, captured, out):
    """One step from the node points against the fixed-point cells (node-level refinement)."""
    work = _work(pk)
    for flat in range(captured.shape[0]):
        if not captured[flat]:
            out[flat] = False
            continue
        out[flat] = not _some_control_safe(flat, work, pk, status, captured)
