"""The LIDAR: exact, batched ray-segment intersection in numpy.

Beam ``b`` of env ``n`` is the ray ``t * d_b`` (``t >= 0``) in the robot frame, with ``d_b`` = (cos, sin)
of the beam offset. For an edge (a, b) in that frame let ``w(p) = cross(p, d)``. The ray hits the edge
iff ``w(a) <= 0 <= w(b)`` (for an edge seen from its outer side, ``cross(a, b) < 0``), at
``t = cross(a, b) / (w(a) - w(b))``. Only edges seen from outside can be a ray's first hit on a convex
piece, so back-facing edges, edges beyond range and (for a field of view <= 180 deg) edges wholly
behind the robot are culled before the ``[K, B]`` work. ``w`` of a vertex shared by two edges is
computed by identical float operations for both, so a ray through a vertex cannot slip between them.
"""

from __future__ import annotations

import math

import numpy as np

from carml_envs.geometry import LocalEdges

CHUNK_ROWS = 512
"""Edges processed per block: keeps the [rows, beams] temporaries in the L2 cache."""


def beam_offsets(n_beams: int, fov: float) -> np.ndarray:
    """Beam angles relative to the heading, from -fov/2 (right) to +fov/2 (left); one beam looks ahead."""
    if n_beams == 1:
        return np.zeros(1)
    return -fov / 2 + np.arange(n_beams) * (fov / (n_beams - 1))


def cast(
    local: LocalEdges, valid: np.ndarray, offsets: np.ndarray, max_range: float, fov: float
) -> np.ndarray:
    """Ranges ``[N, B]`` from the robot centre to the first edge along each beam, clipped to max_range.

    :param local: edges in the robot frames (`carml_envs.geometry.local_edges`), each ``[N, P, V]``.
    :param valid: ``[N, P, V]`` mask; False for padding edges.
    :param offsets: ``[B]`` beam angles relative to the heading (rad).
    """
    n = valid.shape[0]
    cos_b, sin_b = np.cos(offsets), np.sin(offsets)
    keep = valid & (local.cross < 0) & (local.dist_sq < max_range * max_range)
    if fov <= math.pi:
        keep &= (local.ax >= 0) | (local.bx >= 0)
    flat = np.flatnonzero(keep)
    env = flat // keep[0].size
    ax, ay = local.ax.ravel()[flat], local.ay.ravel()[flat]
    bx, by = local.bx.ravel()[flat], local.by.ravel()[flat]
    scale = -1.0 / local.cross.ravel()[flat]
    inv_range = np.zeros((n, offsets.size))
    rows = min(CHUNK_ROWS, flat.size)
    w_a, w_b, tmp = (np.empty((rows, offsets.size)) for _ in range(3))
    for lo in range(0, flat.size, CHUNK_ROWS):
        hi = min(lo + CHUNK_ROWS, flat.size)
        m = hi - lo
        wa, wb, tm = w_a[:m], w_b[:m], tmp[:m]
        np.multiply(ax[lo:hi, None], sin_b, out=wa)
        np.multiply(ay[lo:hi, None], cos_b, out=tm)
        wa -= tm
        np.multiply(bx[lo:hi, None], sin_b, out=wb)
        np.multiply(by[lo:hi, None], cos_b, out=tm)
        wb -= tm
        hit = wa <= 0
        hit &= wb >= 0
        wb -= wa  # (w(b) - w(a)) / -cross(a, b) = 1 / t
        wb *= scale[lo:hi, None]
        wb *= hit
        group_env = env[lo:hi]
        starts = np.flatnonzero(np.r_[True, group_env[1:] != group_env[:-1]])
        ids = group_env[starts]
        inv_range[ids] = np.maximum(inv_range[ids], np.maximum.reduceat(wb, starts, axis=0))
    return 1.0 / np.maximum(inv_range, 1.0 / max_range)
