"""Vehicle rectangles in the plane and the conflict zones they make along two paths.

A vehicle is a ``length`` x ``width`` rectangle whose reference point lies on its path at the
path coordinate ``s`` (arc length, m), with ``ahead`` metres of the rectangle in front of the
reference point (``ahead = 0``: the reference point is the front, ``ahead = length / 2``: the
centre). Two vehicles on two paths collide at ``(s_a, s_b)`` iff their rectangles intersect
(touching counts). The conflict zone of the pair is derived from that set, never chosen:
:func:`overlap_grid` scans it on a grid of step ``h`` and :func:`zone_box` bounds it by a box
widened by one grid step each side (every point of the set lies within one step of a grid point
of it, so the widened box contains the whole set).

Examples
--------
>>> import numpy as np
>>> from hmhs.geometry import overlap_grid, zone_box
>>> east = lambda s: (np.stack([s - 50.0, 0.0 * s], -1), 0.0 * s)          # along y = 0
>>> north = lambda s: (np.stack([0.0 * s, s - 50.0], -1), 0.0 * s + np.pi / 2)
>>> s = np.arange(0.0, 100.0, 0.1)
>>> hit = overlap_grid(east, north, s, s, (4.0, 2.0, 2.0), (4.0, 2.0, 2.0))
>>> (ego, agent) = zone_box(hit, s, s, 0.1)
>>> [round(v, 1) for v in ego + agent]          # |x| <= 1 + 2 around the crossing point
[46.9, 53.1, 46.9, 53.1]
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["overlap_grid", "rectangle_corners", "rectangles_overlap", "zone_box"]

#: A path: coordinates ``s`` (n,) -> (points (n, 2), headings (n,) in rad).
Pose = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def rectangle_corners(xy: np.ndarray, heading: np.ndarray, length: float | np.ndarray,
                      width: float | np.ndarray, ahead: float | np.ndarray = 0.0) -> np.ndarray:
    """Corners ``(..., 4, 2)`` of rectangles with reference point ``xy`` (..., 2) along ``heading``.

    ``ahead`` metres of each rectangle lie in front of its reference point, ``length - ahead``
    behind it; ``width`` is centred on the heading line. Sizes broadcast against ``heading``.

    Examples
    --------
    >>> import numpy as np
    >>> rectangle_corners(np.array([0.0, 0.0]), np.array(0.0), 4.0, 2.0, 2.0).tolist()
    [[2.0, 1.0], [2.0, -1.0], [-2.0, -1.0], [-2.0, 1.0]]
    """
    xy = np.asarray(xy, dtype=float)
    heading = np.asarray(heading, dtype=float)
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    length = np.asarray(length, dtype=float)[..., None]
    width = np.asarray(width, dtype=float)[..., None]
    ahead = np.asarray(ahead, dtype=float)[..., None]
    along = ahead + np.array([0.0, 0.0, -1.0, -1.0]) * length
    across = np.array([0.5, -0.5, -0.5, 0.5]) * width
    x = xy[..., 0:1] + c * along - s * across
    y = xy[..., 1:2] + s * along + c * across
    return np.stack([x, y], axis=-1)


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test for convex quadrilaterals ``a``, ``b`` (..., 4, 2), broadcast: True
    where they intersect (touching counts).

    Examples
    --------
    >>> import numpy as np
    >>> r = rectangle_corners(np.array([[0.0, 0.0], [3.9, 0.0], [4.1, 0.0]]), np.zeros(3), 4.0, 2.0, 2.0)
    >>> rectangles_overlap(r[0], r).tolist()
    [True, True, False]
    """
    out = np.ones(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]), dtype=bool)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=-2) - poly
        normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)  # (..., 4, 2)
        for k in range(4):
            n = normals[..., k, :][..., None, :]
            pa = np.sum(a * n, axis=-1)
            pb = np.sum(b * n, axis=-1)
            out &= ~((pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1)))
    return out


def overlap_grid(pose_a: Pose, pose_b: Pose, s_a: np.ndarray, s_b: np.ndarray,
                 size_a: tuple[float, float, float], size_b: tuple[float, float, float],
                 block: int = 512) -> np.ndarray:
    """``hit[i, j]``: the rectangles at ``s_a[i]`` on path a and ``s_b[j]`` on path b intersect.

    ``size_*`` = ``(length, width, ahead)`` (:func:`rectangle_corners`). Pairs whose reference
    points are farther apart than the sum of the two circumscribed radii (measured from the
    reference point) cannot intersect and are not tested; the rest go through
    :func:`rectangles_overlap` in blocks of ``block`` rows (bounded memory).
    """
    s_a, s_b = np.asarray(s_a, dtype=float), np.asarray(s_b, dtype=float)
    pa, ha = pose_a(s_a)
    pb, hb = pose_b(s_b)
    ca = rectangle_corners(pa, ha, *size_a)
    cb = rectangle_corners(pb, hb, *size_b)

    def radius(size: tuple[float, float, float]) -> float:
        length, width, ahead = size
        return float(np.hypot(max(ahead, length - ahead), 0.5 * width))

    reach = radius(size_a) + radius(size_b)
    hit = np.zeros((len(s_a), len(s_b)), dtype=bool)
    for i0 in range(0, len(s_a), block):
        d = np.linalg.norm(pa[i0:i0 + block, None, :] - pb[None, :, :], axis=-1)
        ii, jj = np.nonzero(d <= reach)
        if len(ii):
            hit[i0 + ii, jj] = rectangles_overlap(ca[i0 + ii], cb[jj])
    return hit


def zone_box(hit: np.ndarray, s_a: np.ndarray, s_b: np.ndarray,
             step: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The box bounding the ``True`` cells of ``hit`` (:func:`overlap_grid`), widened by ``step``
    (the grid step) on every side: ``((a_lo, a_hi), (b_lo, b_hi))``. ``hit`` must hold a True
    cell (ValueError otherwise)."""
    if not hit.any():
        raise ValueError("the paths never overlap")
    ia, ib = np.nonzero(hit)
    return ((float(s_a[ia.min()] - step), float(s_a[ia.max()] + step)),
            (float(s_b[ib.min()] - step), float(s_b[ib.max()] + step)))
