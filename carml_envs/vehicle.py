"""The vehicle: a kinematic bicycle, integrated exactly over one step.

The pose (x, y, theta) is the rear-axle centre, which is also the centre of the robot's disc. Per step
the action commands a forward speed ``v = a[0] * max_speed`` (negative reverses) and a steering angle
``delta = a[1] * max_steer`` (positive turns left), both held for ``dt``. The model has no hidden
velocity, so it is Markov in the observed pose. With constant v and delta the rear axle follows an arc
of curvature tan(delta) / wheelbase; the closed form below is exact (no Euler error) and stable as the
curvature goes to zero.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

_Angles = TypeVar("_Angles", np.ndarray, np.float64)


def wrap_angle(theta: _Angles) -> _Angles:
    """Angles mapped to [-pi, pi)."""
    return (theta + np.pi) % (2 * np.pi) - np.pi


def bicycle_step(
    pose: np.ndarray, speed: np.ndarray, steer: np.ndarray, dt: float, wheelbase: float
) -> np.ndarray:
    """Poses ``[N, 3]`` after driving each of ``pose[N, 3]`` at ``speed[N]`` (m/s) and ``steer[N]`` (rad)."""
    turn = speed * np.tan(steer) * (dt / wheelbase)  # heading change over the step
    half = 0.5 * turn
    chord = speed * dt * np.sinc(half / np.pi)  # arc length * sin(half) / half
    heading = pose[:, 2] + half
    out = np.empty_like(pose)
    out[:, 0] = pose[:, 0] + chord * np.cos(heading)
    out[:, 1] = pose[:, 1] + chord * np.sin(heading)
    out[:, 2] = wrap_angle(pose[:, 2] + turn)
    return out
