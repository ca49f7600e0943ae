"""`CarmlNavEnv`: the single gymnasium environment (a batch of one over `NavBatch`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from carml_envs.batch import NavBatch, action_space, observation_space
from carml_envs.config import NavConfig
from carml_envs.tasks import NavTask, check_task, sample_tasks
from carml_envs.vec_env import batched_vec_env

if TYPE_CHECKING:
    from carml_envs.rendering import NavRenderer

_ZERO = np.zeros(1, dtype=np.int64)


class CarmlNavEnv(gym.Env):
    """
    ## Description

    A 2-D car-like robot (a disc on a kinematic bicycle) with a 129-beam LIDAR must drive to a goal in
    a square arena among random convex polygon obstacles, without touching an obstacle or a wall. This
    is the environment of "Collision Avoidance Robotics via Meta-Learning" (CARML). Every task
    (`NavTask`: obstacles, start pose, goal pose) is generated from an integer seed; see `sample_tasks`,
    `reset_task` and `get_task` for the meta-learning task API.

    ## Action Space

    `Box(-1, 1, (2,), float32)`. `a[0]` is the forward speed command for the step (`a[0] * max_speed`
    m/s, negative drives backwards), `a[1]` the steering angle (`a[1] * max_steer` rad, positive turns
    left). Out-of-range actions are clipped; NaN or inf raise `ValueError`.

    ## Observation Space

    `Box(shape=(135,), float32)`, world frame, counter-clockwise angles, raw SI units by default:

    | Index    | Observation                                                         | Min  | Max          |
    |----------|---------------------------------------------------------------------|------|--------------|
    | 0-128    | LIDAR range of beam i at heading + (-90 + i * 180/128) deg (m)      | 0    | lidar_range  |
    | 129, 130 | robot x, y (m)                                                      | 0    | arena_size   |
    | 131      | robot heading theta (rad)                                           | -pi  | pi           |
    | 132, 133 | goal x, y (m)                                                       | 0    | arena_size   |
    | 134      | goal heading (rad; observed, as in the paper, but not required)     | -pi  | pi           |

    Ranges are measured from the robot centre (beam 0 points right, 64 ahead, 128 left). With
    `normalize_obs=True` the ranges are divided by `lidar_range`, positions mapped to `2 x / arena_size
    - 1` and headings divided by pi.

    With `relative_goal=True` (opt-in; the default above is the paper's observation) obs[132:135] hold
    the goal in the robot's frame instead, so that a policy need not learn the bearing from world
    coordinates. With d the centre distance to the goal and b = wrap(atan2(gy - y, gx - x) - theta) the
    bearing in [-pi, pi] (positive: the goal is to the left):

    | Index    | Observation (`relative_goal=True`)                                  | Min     | Max    |
    |----------|---------------------------------------------------------------------|---------|--------|
    | 132      | goal forward offset d cos b (m)                                     | -D      | D      |
    | 133      | goal leftward offset d sin b (m)                                    | -D      | D      |
    | 134      | goal bearing b (rad)                                                | -pi     | pi     |

    D = arena_size * sqrt(2), the arena diagonal. With `normalize_obs=True` as well, the offsets are
    divided by D and the bearing by pi (all in [-1, 1]). The goal's own heading is then not observed.

    Hidden-task families: with `hide_goal=True` (`CarmlNavHiddenGoal-v0`) obs[132:135] are the constant 0,
    and the reward alone reveals the goal. With `random_dynamics=True` (`CarmlNavDynamics-v0`) each task's
    car has hidden `VehicleDynamics` (steering offset, steering gain of either sign, speed gain). With
    `observe_task=True` (the oracle) the hidden quantities follow obs[135:]: the three goal entries as they
    would be observed with `hide_goal`, then (steer_offset, steer_gain, speed_gain) with `random_dynamics`.

    ## Rewards

    `reward="progress"` (default, designed to learn): `25 (d_prev - d) + 100 [goal] - 25 [collision]
    - 0.01` per step, d the distance to the goal. `reward="r1"` is the paper's R1: `-0.2 d (+goal_bonus
    on the goal) + r_obstacle`, `r_obstacle = -1.5` if clearance < critical_radius, `-0.2 (safety_radius -
    clearance)` if below safety_radius, else 0 (defaults 200, 0.25, 0.75). `reward="r2"` is the paper's
    R2: +200 goal, -100 collision, -1 otherwise. All parameters are kwargs (see `NavConfig`).

    ## Starting State

    The start pose of the task: sampled per task, uniform in the arena shrunk by `obstacle_gap` with a
    uniform heading, at least `min_start_goal_dist` (4 m) from the goal; or `start_pose`
    (1, 1, pi/4) for every task when `fixed_start=True`. With no task set, every `reset()` draws a fresh
    training task from the env's `np_random`.

    ## Episode End

    Terminated when the robot's disc touches an obstacle or a wall (`info["collision"]`, clearance <= 0)
    or its centre is within `goal_radius` of the goal (`info["is_success"]`); a collision wins if both
    happen in one step. Truncated after `horizon` (300) steps; the registered `CarmlNav-v0` also carries
    a `TimeLimit(300)`, so a longer horizon through `gym.make` also needs `max_episode_steps=horizon`
    (`CarmlNavVecEnv` and `gym.make_vec` follow `horizon` alone). `info` holds `is_success`,
    `collision`, `dist_to_goal` and `clearance`.

    ## Arguments

    `gym.make("CarmlNav-v0", render_mode=None, **kwargs)` with any `NavConfig` field as a kwarg, e.g.
    `reward="r1", goal_bonus=0` (paper experiment 1), `reward="r1", critical_radius=1.0,
    safety_radius=2.0` (experiment 2), `reward="r2", fixed_start=True` (experiment 3). Defaults: a 10 m
    arena, 3-6 obstacles of 0.6-1.6 m, lidar_range 5 m, robot_radius 0.2 m, goal_radius 0.3 m, dt 0.1 s,
    max_speed 1 m/s, max_steer 0.6 rad, wheelbase 0.3 m. `normalize_obs=False` (raw SI units) and
    `relative_goal=False` (world-frame goal pose) keep the paper's observation; `relative_goal=True` gives
    the goal in the robot's frame (see Observation Space). `render_mode` is "rgb_array" or "human".
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}
    # The batched SB3 VecEnv of this env, as a ``vec_env_cls`` (env factories -> VecEnv): what sb3_maml
    # and carml_tools.zoo build for a CarmlNav id, found on the env class, so they need not know this package.
    sb3_vec_env_cls = staticmethod(batched_vec_env)

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'human', 'rgb_array'")
        self.config = NavConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.config)
        self.action_space = action_space()
        self._batch = NavBatch(1, self.config)
        self._fixed_task: NavTask | None = None
        self._renderer: NavRenderer | None = None

    # Task API (pytorch-maml-rl names, with the learn2learn / Meta-World alias set_task).
    def sample_tasks(self, n: int, split: str = "train") -> list[NavTask]:
        """``n`` tasks of ``split`` ("train" or "test"), drawn from this env's ``np_random``."""
        return sample_tasks(n, split, self.np_random, self.config)

    def reset_task(self, task: NavTask | None) -> None:
        """Use ``task`` for every later `reset()`; ``None`` returns to a fresh training task per reset."""
        if task is not None:
            check_task(task, self.config)
        self._fixed_task = task

    set_task = reset_task

    def get_task(self) -> NavTask | None:
        """The task set by `reset_task`, else the current episode's task (None before any reset)."""
        return self._fixed_task if self._fixed_task is not None else self._batch.tasks[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and "task" in options:
            self.reset_task(options["task"])
        task = self._fixed_task or sample_tasks(1, "train", self.np_random, self.config)[0]
        self._batch.load(0, task)
        obs, clear = self._batch.observe(_ZERO)
        info = {
            "is_success": False,
            "collision": False,
            "dist_to_goal": float(self._batch.dist_to_goal[0]),
            "clearance": float(clear[0]),
        }
        if self.render_mode == "human":
            self.render()
        return obs[0], info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action)
        if action.size != 2:
            raise ValueError(f"action must hold 2 floats (thrust, steering), got shape {action.shape}")
        result = self._batch.step(action.reshape(1, 2))
        info = {
            "is_success": bool(result.success[0]),
            "collision": bool(result.collision[0]),
            "dist_to_goal": float(result.dist_to_goal[0]),
            "clearance": float(result.clearance[0]),
        }
        if self.render_mode == "human":
            self.render()
        return (
            result.obs[0],
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            info,
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from carml_envs.rendering import NavRenderer

        if self._renderer is None:
            self._renderer = NavRenderer(self.config, human=self.render_mode == "human")
        return self._renderer.draw(self._batch, 0)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
