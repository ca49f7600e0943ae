"""Edges seen from the robot: the shared first stage of the LIDAR and collision kernels.

World layout arrays are ``edges[4, N, P, V]`` = (ax, ay, bx, by) of V edges of P convex pieces per env.
Obstacle pieces run counter-clockwise and the arena walls form one clockwise piece, so that for a robot
in free space every edge it can see first has the robot on its outer side (``cross < 0``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class LocalEdges(NamedTuple):
    """Edge endpoints in the robot frame (x ahead, y left), each ``[N, P, V]``, with two per-edge facts:
    ``cross`` = cross(a, b) (negative when the robot is on the edge's outer side) and ``dist_sq``, the
    squared distance from the robot centre to the segment."""

    ax: np.ndarray
    ay: np.ndarray
    bx: np.ndarray
    by: np.ndarray
    cross: np.ndarray
    dist_sq: np.ndarray


def wall_edges(arena_size: float) -> np.ndarray:
    """The arena walls as one clockwise piece, ``[4, 4]`` = (ax, ay, bx, by) x 4 edges."""
    s = float(arena_size)
    corners = np.array([[0.0, 0.0], [0.0, s], [s, s], [s, 0.0]])
    nxt = np.roll(corners, -1, axis=0)
    return np.stack([corners[:, 0], corners[:, 1], nxt[:, 0], nxt[:, 1]])


def local_edges(pose: np.ndarray, edges: np.ndarray) -> LocalEdges:
    """Translate and rotate ``edges[4, N, P, V]`` into the frames of ``pose[N, 3]`` = (x, y, theta)."""
    x, y, theta = (pose[:, i, None, None] for i in range(3))
    c, s = np.cos(theta), np.sin(theta)
    ax, ay = edges[0] - x, edges[1] - y
    bx, by = edges[2] - x, edges[3] - y
    lax, lay = c * ax + s * ay, c * ay - s * ax
    lbx, lby = c * bx + s * by, c * by - s * bx
    cross = lax * lby - lay * lbx
    # Closest point of segment a + u (b - a), u in [0, 1], to the origin.
    ex, ey = lbx - lax, lby - lay
    length_sq = ex * ex + ey * ey
    u = np.clip(-(lax * ex + lay * ey) / np.maximum(length_sq, 1e-300), 0.0, 1.0)
    px, py = lax + u * ex, lay + u * ey
    return LocalEdges(lax, lay, lbx, lby, cross, px * px + py * py)
