"""``MetaWorldML1-v0``: one Meta-World ML1 benchmark (e.g. ``task_name="reach-v3"``) with the task API.

ML1 is one manipulation skill whose tasks differ in object and goal positions, with the benchmark's own
50 train and 50 test tasks (``metaworld.ML1(task_name, seed=benchmark_seed)``): ``sample_tasks(n,
split)`` draws from those of ``split`` with this env's ``np_random``, ``reset_task(task)`` sets one
(Meta-World's ``set_task``), ``get_task()`` returns it; without a task set every reset draws a train
task. The benchmark object (about 1 s and 20 MB to build) is built once per process and shared by every
sub-env. Horizon 500, Meta-World's ``max_path_length``. Meta-World reports ``info["success"]`` per step;
``info["is_success"]``, what MAML and SB3 read at an episode's end, holds 1 from the first successful step
on (Meta-World's convention: an episode succeeds if any of its steps does). Needs the ``metaworld``
extra (``pip install "carml[metaworld]"``).
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np

try:
    import metaworld
except ImportError as error:
    raise ImportError(
        f'MetaWorldML1-v0 needs Meta-World: pip install "carml[metaworld]" ({error})'
    ) from error

from sb3_maml.envs.navigation import SPLITS

HORIZON = 500


@functools.lru_cache(maxsize=8)
def benchmark(task_name: str, benchmark_seed: int) -> Any:
    """The ``metaworld.ML1`` of ``task_name``, built once per process and seed."""
    if task_name not in metaworld.ML1.ENV_NAMES:
        raise ValueError(f"unknown ML1 task_name {task_name!r}; valid: {', '.join(metaworld.ML1.ENV_NAMES)}")
    return metaworld.ML1(task_name, seed=benchmark_seed)


class MetaWorldML1Env(gym.Env):
    """One ML1 skill's Meta-World env behind the task API (see the module docstring).

    :param task_name: the ML1 skill, e.g. ``"reach-v3"``
    :param benchmark_seed: the seed of ``metaworld.ML1``, which fixes its train and test tasks

    ``metaworld_env`` is the Meta-World env underneath; ``ml1`` the shared benchmark.
    """

    metadata = {"render_modes": []}

    def __init__(self, task_name: str = "reach-v3", benchmark_seed: int = 0) -> None:
        self.task_name = task_name
        self.ml1 = benchmark(task_name, benchmark_seed)
        self.metaworld_env = self.ml1.train_classes[task_name]()
        self.metaworld_env.set_task(self.ml1.train_tasks[0])  # a valid state until a task is set
        self.observation_space = self.metaworld_env.observation_space
        self.action_space = self.metaworld_env.action_space
        self._task: Any = None
        self._succeeded = False

    def sample_tasks(self, n: int, split: str = "train") -> list[Any]:
        """``n`` of the benchmark's ``split`` tasks, drawn with replacement from this env's ``np_random``."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        pool = self.ml1.train_tasks if split == "train" else self.ml1.test_tasks
        return [pool[i] for i in self.np_random.integers(len(pool), size=int(n))]

    def reset_task(self, task: Any) -> None:
        """Fix the task of the following episodes (None: draw a train task at every reset)."""
        if task is not None and getattr(task, "env_name", None) != self.task_name:
            raise ValueError(f"not a task of ML1 {self.task_name!r}: {task!r}")
        self._task = task

    set_task = reset_task

    def get_task(self) -> Any:
        return self._task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = self._task if self._task is not None else self.sample_tasks(1)[0]
        self.metaworld_env.set_task(task)
        self._succeeded = False
        inner_seed = None if seed is None else int(self.np_random.integers(2**31))
        obs, info = self.metaworld_env.reset(seed=inner_seed)
        return obs, {**info, "is_success": False}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.metaworld_env.step(action)
        self._succeeded = self._succeeded or bool(info.get("success", 0.0))
        return obs, float(reward), terminated, truncated, {**info, "is_success": self._succeeded}

    def close(self) -> None:
        self.metaworld_env.close()
