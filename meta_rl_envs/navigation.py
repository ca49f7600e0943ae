"""``Navigation2D-v0``: the MAML paper's 2-D point navigation, with the task API.

A point starts at the origin and moves by ``0.1 * action`` per step; each task is a goal drawn
uniformly from [-0.5, 0.5]^2, the reward is minus the distance to the goal, and an episode ends when
the point is within 0.01 of the goal in both coordinates or after 100 steps (as in Finn et al. 2017 and
pytorch-maml-rl's ``2DNavigation-v0``, whose action box is [-0.1, 0.1]; here the unit box is scaled).
``Navigation2DVecEnv`` steps many such points in one numpy call, with the same transitions; the env class
declares it (``sb3_vec_env_cls``), so ``MAML("MlpPolicy", "Navigation2D-v0")`` samples a whole meta-batch
in one batched round. Tasks: ``sample_tasks(n, split="train"|"test")``; both splits are goals uniform in
the square (the MAML paper tests on fresh goals of the training distribution), drawn from separate streams.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

HORIZON = 100
STEP_SIZE = 0.1
GOAL_TOLERANCE = 0.01


SPLITS = ("train", "test")
_TEST_STREAM = 0x7E57  # the test split's goals come from their own stream, keyed by the env's generator


def _sample_goals(rng: np.random.Generator, n: int, split: str = "train") -> list[dict[str, np.ndarray]]:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    if split == "test":
        rng = np.random.default_rng([_TEST_STREAM, int(rng.integers(2**32))])
    return [{"goal": g} for g in rng.uniform(-0.5, 0.5, size=(int(n), 2))]


class Navigation2DEnv(gym.Env):
    """2-D point navigation: observation = position, action = unit-box velocity, reward = -distance."""

    # Set below, once ``batched_vec_env`` is defined.
    sb3_vec_env_cls: ClassVar[Callable[..., VecEnv]]

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._task: dict[str, np.ndarray] | None = None
        self._goal = np.zeros(2)
        self._state = np.zeros(2)
        self._t = 0

    def sample_tasks(self, n: int, split: str = "train") -> list[dict[str, np.ndarray]]:
        """``n`` goals of ``split``, drawn from this env's generator."""
        return _sample_goals(self.np_random, n, split)

    def reset_task(self, task: dict[str, np.ndarray] | None) -> None:
        self._task = task

    set_task = reset_task

    def get_task(self) -> dict[str, np.ndarray] | None:
        return self._task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = self._task if self._task is not None else self.sample_tasks(1)[0]
        self._goal = np.asarray(task["goal"], dtype=np.float64)
        self._state = np.zeros(2)
        self._t = 0
        return self._state.astype(np.float32), {}

    def step(self, action):
        self._state = self._state + STEP_SIZE * np.clip(action, -1.0, 1.0)
        self._t += 1
        delta = self._state - self._goal
        reached = bool(np.all(np.abs(delta) < GOAL_TOLERANCE))
        reward = -float(np.linalg.norm(delta))
        return self._state.astype(np.float32), reward, reached, self._t >= HORIZON, {"is_success": reached}


class Navigation2DVecEnv(VecEnv):
    """``n_envs`` point navigators stepped in one numpy call; SB3 auto-reset semantics."""

    def __init__(self, n_envs: int) -> None:
        env = Navigation2DEnv()
        super().__init__(n_envs, env.observation_space, env.action_space)
        self._rngs = [np.random.default_rng() for _ in range(n_envs)]
        self._tasks: list[dict[str, np.ndarray] | None] = [None] * n_envs
        self._goals = np.zeros((n_envs, 2))
        self._states = np.zeros((n_envs, 2))
        self._t = np.zeros(n_envs, dtype=np.int64)
        self._actions = np.zeros((n_envs, 2))

    def _reset_one(self, i: int) -> None:
        task = self._tasks[i]
        if task is None:
            task = _sample_goals(self._rngs[i], 1)[0]
        self._goals[i] = task["goal"]
        self._states[i] = 0.0
        self._t[i] = 0

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            if self._seeds[i] is not None:
                self._rngs[i] = np.random.default_rng(self._seeds[i])
            self._reset_one(i)
        self._reset_seeds()
        return self._states.astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)

    def step_wait(self):
        self._states = self._states + STEP_SIZE * self._actions
        self._t += 1
        delta = self._states - self._goals
        rewards = -np.linalg.norm(delta, axis=1)
        reached = np.all(np.abs(delta) < GOAL_TOLERANCE, axis=1)
        truncated = (self._t >= HORIZON) & ~reached
        dones = reached | truncated
        obs = self._states.astype(np.float32)
        infos: list[dict[str, Any]] = [{"is_success": bool(r)} for r in reached]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i])
            self._reset_one(i)
        return self._states.astype(np.float32), rewards.astype(np.float32), dones, infos

    def sample_tasks(self, n: int, split: str = "train") -> list[dict[str, np.ndarray]]:
        return _sample_goals(self._rngs[0], n, split)

    def close(self) -> None:
        pass

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name in ("sample_tasks", "reset_task", "set_task", "get_task"):
            return [partial(self.env_method, attr_name, indices=[i]) for i in self._indices(indices)]
        if attr_name == "render_mode":
            return [None] * len(self._indices(indices))
        if attr_name == "np_random":
            return [self._rngs[i] for i in self._indices(indices)]
        raise AttributeError(attr_name)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if attr_name != "np_random":
            raise AttributeError(attr_name)
        for i in self._indices(indices):
            self._rngs[i] = value

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = self._indices(indices)
        if method_name in ("reset_task", "set_task"):
            for i in idx:
                self._tasks[i] = method_args[0]
            return [None] * len(idx)
        if method_name == "get_task":
            return [self._tasks[i] for i in idx]
        if method_name == "sample_tasks":
            return [_sample_goals(self._rngs[i], *method_args) for i in idx]
        raise AttributeError(method_name)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))


def batched_vec_env(env_fns: Sequence[Callable[[], gym.Env]], **vec_env_kwargs: Any) -> Navigation2DVecEnv:
    """SB3's ``vec_env_cls`` for Navigation2D: one ``Navigation2DVecEnv`` of ``len(env_fns)`` points (the
    env has no kwargs, so no factory needs calling)."""
    if not env_fns:
        raise ValueError("batched_vec_env needs at least one env factory")
    return Navigation2DVecEnv(len(env_fns))


Navigation2DEnv.sb3_vec_env_cls = staticmethod(batched_vec_env)
