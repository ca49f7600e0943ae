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
    inv_range = np.zeros((n, offsets.size))
    if flat.size == 0:
        return np.full((n, offsets.size), float(max_range))
    env = flat // keep[0].size
    # Order rows by their rank among their env's rows: a run of equal rank holds distinct envs, so the
    # max over an env's edges becomes a few row-wise maxima (reduceat and maximum.at are far slower).
    first = np.flatnonzero(np.r_[True, env[1:] != env[:-1]])
    rank = np.arange(env.size) - np.repeat(first, np.diff(np.r_[first, env.size]))
    order = np.argsort(rank, kind="stable")
    flat, env = flat[order], env[order]
    bounds = np.searchsorted(rank[order], np.arange(rank.max() + 2)).tolist()
    ax, ay = local.ax.ravel()[flat], local.ay.ravel()[flat]
    bx, by = local.bx.ravel()[flat], local.by.ravel()[flat]
    scale = -1.0 / local.cross.ravel()[flat]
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
        if n == 1:
            np.maximum(inv_range[0], wb.max(axis=0), out=inv_range[0])
            continue
        for r in range(len(bounds) - 1):
            start, stop = max(bounds[r], lo), min(bounds[r + 1], hi)
            if start < stop:
                ids = env[start:stop]
                inv_range[ids] = np.maximum(inv_range[ids], wb[start - lo : stop - lo])
    return 1.0 / np.maximum(inv_range, 1.0 / max_range)
