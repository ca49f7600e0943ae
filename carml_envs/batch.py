"""`NavBatch`: the state of N CarmlNav worlds and one batched step over the kernels.

Both `CarmlNavEnv` (N = 1) and `CarmlNavVecEnv` (N = n_envs) are thin shells around this class, so a
single env and a vector env give the same transitions by construction. Each world's layout is stored
as padded edge arrays ``edges[4, N, P, V]`` (piece 0 = the walls, then the task's convex pieces; unused
slots repeat an existing edge and are masked out of the LIDAR), written once per task load.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from gymnasium import spaces

from carml_envs.collision import clearance
from carml_envs.config import NavConfig
from carml_envs.geometry import local_edges, wall_edges
from carml_envs.lidar import beam_offsets, cast
from carml_envs.rewards import get_reward
from carml_envs.tasks import NavTask
from carml_envs.vehicle import bicycle_step, wrap_angle


class StepResult(NamedTuple):
    """Per-env arrays of one batched step."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    collision: np.ndarray
    dist_to_goal: np.ndarray
    clearance: np.ndarray


def observation_space(config: NavConfig) -> spaces.Box:
    """The 135-float observation box (raw SI units, or the fixed normalisation of `normalize_obs`).

    With ``relative_goal`` the goal entries are (forward, leftward, bearing): offsets within the arena
    diagonal ``arena_size * sqrt(2)`` (normalised: divided by it, so in [-1, 1]), bearing in [-pi, pi]
    (normalised: divided by pi).
    """
    b = config.lidar_beams
    if config.normalize_obs:
        low = np.r_[np.zeros(b), -np.ones(6)]
        high = np.ones(b + 6)
    else:
        robot_low, robot_high = [0.0, 0.0, -np.pi], [config.arena_size, config.arena_size, np.pi]
        if config.relative_goal:
            diag = config.arena_size * np.sqrt(2.0)
            goal_low, goal_high = [-diag, -diag, -np.pi], [diag, diag, np.pi]
        else:
            goal_low, goal_high = robot_low, robot_high
        low = np.r_[np.zeros(b), robot_low, goal_low]
        high = np.r_[np.full(b, config.lidar_range), robot_high, goal_high]
    observed_goal = (low[b + 3 :].copy(), high[b + 3 :].copy())  # the goal entries' bounds when observed
    if config.hide_goal:
        # The constant 0 lies in the range: check_env's bounds hold, and the shape stays 135.
        low[b + 3 :] = np.minimum(low[b + 3 :], 0.0)
        high[b + 3 :] = np.maximum(high[b + 3 :], 0.0)
    if config.observe_task:
        extra_low, extra_high = [], []
        if config.hide_goal:  # the goal entries as they would be observed
            extra_low += list(observed_goal[0])
            extra_high += list(observed_goal[1])
        if config.random_dynamics:
            offset, gain, speed = config.steer_offset_range, config.steer_gain_range, config.speed_gain_range
            extra_low += [offset[0], -gain[1], speed[0]]
            extra_high += [offset[1], gain[1], speed[1]]
        low, high = np.r_[low, extra_low], np.r_[high, extra_high]
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def relative_goal(pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The goal in each robot's frame, ``[N, 3]``: (d cos b, d sin b, b).

    d is the centre distance to the goal and b = wrap(atan2(gy - y, gx - x) - theta) in [-pi, pi) the
    bearing (positive: the goal is to the left). The offsets are the world offset rotated by -theta.
    """
    dx, dy = goal[:, 0] - pose[:, 0], goal[:, 1] - pose[:, 1]
    cos, sin = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    out = np.empty_like(pose)
    out[:, 0] = cos * dx + sin * dy
    out[:, 1] = cos * dy - sin * dx
    out[:, 2] = wrap_angle(np.arctan2(dy, dx) - pose[:, 2])
    return out


def action_space() -> spaces.Box:
    """a[0] forward speed command, a[1] steering angle, both in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


class NavBatch:
    """N worlds stepped together: poses, goals, step counters and padded layout arrays."""

    def __init__(self, n: int, config: NavConfig) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"the number of envs must be an integer >= 1, got {n!r}")
        self.n = int(n)
        self.config = config
        self.offsets = beam_offsets(config.lidar_beams, config.lidar_fov)
        self._reward_fn = get_reward(config.reward).fn
        self._reward_params = config.reward_params
        self._walls = wall_edges(config.arena_size)
        self.tasks: list[NavTask | None] = [None] * self.n
        self.pose = np.zeros((self.n, 3))
        self.goal = np.zeros((self.n, 3))
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.dist_to_goal = np.zeros(self.n)
        # Each world's hidden vehicle parameters (its task's VehicleDynamics), columns (steer_offset,
        # steer_gain, speed_gain); nominal (0, 1, 1) leaves the nominal car's arithmetic unchanged.
        self.dynamics = np.tile([0.0, 1.0, 1.0], (self.n, 1))
        self.ranges = np.full((self.n, config.lidar_beams), config.lidar_range)
        self._allocate(1, 4)
        b, size = config.lidar_beams, config.arena_size
        if config.normalize_obs:
            pose_scale, pose_shift = [2 / size, 2 / size, 1 / np.pi], [-1.0, -1.0, 0.0]
            if config.relative_goal:
                diag = size * np.sqrt(2.0)
                goal_scale, goal_shift = [1 / diag, 1 / diag, 1 / np.pi], [0.0, 0.0, 0.0]
            else:
                goal_scale, goal_shift = pose_scale, pose_shift
            self._obs_scale = np.r_[np.full(b, 1 / config.lidar_range), pose_scale, goal_scale]
            self._obs_shift = np.r_[np.zeros(b), pose_shift, goal_shift]
        else:
            self._obs_scale = self._obs_shift = None

    def _allocate(self, pieces: int, edges: int) -> None:
        """(Re)allocate the layout arrays for ``pieces`` x ``edges`` slots and rewrite every world."""
        self.edges = np.empty((4, self.n, pieces, edges))
        self.valid = np.zeros((self.n, pieces, edges), dtype=bool)
        wall_piece = self._walls[:, np.arange(edges) % 4 * (np.arange(edges) < 4)]
        self._blank = np.broadcast_to(wall_piece[:, None, :], (4, pieces, edges)).copy()
        for i, task in enumerate(self.tasks):
            self._write(i, task)

    def _write(self, i: int, task: NavTask | None) -> None:
        self.edges[:, i] = self._blank
        self.valid[i] = False
        self.valid[i, 0, :4] = True
        if task is None or task.edges.shape[1] == 0:
            return
        _, p, v = task.edges.shape
        self.edges[:, i, 1 : 1 + p, :v] = task.edges
        self.edges[:, i, 1 : 1 + p, v:] = task.edges[:, :, :1]
        self.valid[i, 1 : 1 + p, :v] = task.edge_mask

    def load(self, i: int, task: NavTask) -> None:
        """Start a new episode of world ``i`` in ``task`` (already checked against the config)."""
        _, p, v = task.edges.shape
        _, pieces, edges = self.edges.shape[1:]
        self.tasks[i] = task
        if p + 1 > pieces or v > edges:
            self._allocate(max(p + 1, pieces), max(v, edges))
        else:
            self._write(i, task)
        self.pose[i] = task.start
        self.pose[i, 2] = wrap_angle(np.float64(task.start[2]))
        self.goal[i] = task.goal
        self.goal[i, 2] = wrap_angle(np.float64(task.goal[2]))
        self.dynamics[i] = task.dynamics.as_array()
        self.steps[i] = 0
        self.dist_to_goal[i] = np.hypot(self.goal[i, 0] - self.pose[i, 0], self.goal[i, 1] - self.pose[i, 1])

    def observe(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observations ``[len(idx), 135]`` and clearances of worlds ``idx`` (after `load`)."""
        local = local_edges(self.pose[idx], self.edges[:, idx])
        cfg = self.config
        ranges = cast(local, self.valid[idx], self.offsets, cfg.lidar_range, cfg.lidar_fov)
        self.ranges[idx] = ranges
        obs = self._assemble(ranges, self.pose[idx], self.goal[idx], self.dynamics[idx])
        return obs, clearance(local, cfg.robot_radius)

    def _assemble(
        self, ranges: np.ndarray, pose: np.ndarray, goal: np.ndarray, dynamics: np.ndarray
    ) -> np.ndarray:
        cfg = self.config
        b = cfg.lidar_beams
        obs = np.empty((ranges.shape[0], b + 6))
        obs[:, :b] = ranges
        obs[:, b : b + 3] = pose
        obs[:, b + 3 :] = relative_goal(pose, goal) if cfg.relative_goal else goal
        if self._obs_scale is not None:
            obs *= self._obs_scale
            obs += self._obs_shift
        if cfg.observe_task:
            hidden = [obs[:, b + 3 :].copy()] if cfg.hide_goal else []
            hidden += [dynamics] if cfg.random_dynamics else []
            obs = np.concatenate([obs, *hidden], axis=1)
        if cfg.hide_goal:
            obs[:, b + 3 : b + 6] = 0.0
        return obs.astype(np.float32)

    def step(self, action: np.ndarray, rows: np.ndarray | None = None) -> StepResult:
        """Advance worlds ``rows`` (default all) by one step of ``action[len(rows), 2]`` (clipped to
        [-1, 1]; NaN/inf raise); the other worlds do not move. The result covers ``rows`` only."""
        action = np.asarray(action, dtype=np.float64)
        n = self.n if rows is None else len(rows)
        if action.shape != (n, 2):
            raise ValueError(f"actions must have shape ({n}, 2), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"actions must be finite, got {action[~np.isfinite(action).all(axis=1)]}")
        action = np.clip(action, -1.0, 1.0)
        cfg = self.config
        sel = slice(None) if rows is None else rows
        edges = self.edges if rows is None else self.edges[:, rows]
        valid = self.valid if rows is None else self.valid[rows]
        goal = self.goal if rows is None else self.goal[rows]
        dynamics = self.dynamics if rows is None else self.dynamics[rows]
        speed = action[:, 0] * cfg.max_speed * dynamics[:, 2]
        # The wheels' stops: a no-op for the nominal car, whose commands stay within max_steer.
        steer = np.clip(
            action[:, 1] * cfg.max_steer * dynamics[:, 1] + dynamics[:, 0], -cfg.max_steer, cfg.max_steer
        )
        pose = bicycle_step(self.pose[sel], speed, steer, cfg.dt, cfg.wheelbase)
        self.pose[sel] = pose
        self.steps[sel] += 1
        local = local_edges(pose, edges)
        clear = clearance(local, cfg.robot_radius)
        ranges = cast(local, valid, self.offsets, cfg.lidar_range, cfg.lidar_fov)
        self.ranges[sel] = ranges
        dist = np.hypot(goal[:, 0] - pose[:, 0], goal[:, 1] - pose[:, 1])
        collision = clear <= 0
        success = (dist <= cfg.goal_radius) & ~collision
        reward = self._reward_fn(
            dist_to_goal=dist,
            prev_dist_to_goal=self.dist_to_goal[sel],
            clearance=clear,
            success=success,
            collision=collision,
            **self._reward_params,
        )
        self.dist_to_goal[sel] = dist
        terminated = collision | success
        truncated = (self.steps[sel] >= cfg.horizon) & ~terminated
        obs = self._assemble(ranges, pose, goal, dynamics)
        return StepResult(obs, reward, terminated, truncated, success, collision, dist, clear)
