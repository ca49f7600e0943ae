"""Signed clearance of the robot's disc: the collision test and R1's d_obs."""

from __future__ import annotations

import numpy as np

from carml_envs.geometry import LocalEdges


def clearance(local: LocalEdges, robot_radius: float) -> np.ndarray:
    """Distance ``[N]`` from the robot's disc to the nearest obstacle edge or wall.

    Positive in free space, <= 0 when the disc touches or overlaps an obstacle; negative (minus the
    centre's distance to the nearest edge, minus the radius) when the centre is inside a piece, which
    a robot whose steps are shorter than its radius never reaches but a hand-made state might.
    """
    n = local.dist_sq.shape[0]
    dist = np.sqrt(local.dist_sq.reshape(n, -1).min(axis=1))
    # Inside a convex (counter-clockwise) piece <=> on the inner side of all its edges.
    inside = np.all(local.cross >= 0, axis=2).any(axis=1)
    return np.where(inside, -dist, dist) - robot_radius
