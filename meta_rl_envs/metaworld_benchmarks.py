"""Meta-World's meta-learning benchmarks with the task API: ``MetaWorldML1-v0`` and ``MetaWorldML10-v0``.

- ML1 (``task_name=``, e.g. ``"reach-v3"``) is one manipulation skill whose tasks differ in object and
  goal positions: the benchmark's own 50 train and 50 test tasks (``metaworld.ML1``).
- ML10 is ten train skills (50 tasks each) and five test skills held out from them (``metaworld.ML10``):
  meta-test is adaptation to a skill never trained on.

``sample_tasks(n, split)`` draws from the benchmark's tasks of ``split`` with this env's ``np_random``,
``reset_task(task)`` sets one (Meta-World's ``set_task``), ``get_task()`` returns it; without a task set
every reset draws a train task. The benchmark object (1-13 s and 20-200 MB to build) is built once per
process and shared by every sub-env. Each sub-env builds a skill's Meta-World env the first time one of its
tasks is set and keeps it (about 23 MB each): rebuilding on every switch would cost 0.2 s per sub-env and
task, more than the episodes. Horizon 500, Meta-World's ``max_path_length``. Meta-World reports
``info["success"]`` per step; ``info["is_success"]``, what MAML and SB3 read at an episode's end, holds 1
from the first successful step on (Meta-World's convention: an episode succeeds if any of its steps does).
Needs the ``metaworld`` extra (``pip install "sb3-maml[metaworld]"``).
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
        f'the Meta-World envs need Meta-World: pip install "sb3-maml[metaworld]" ({error})'
    ) from error

from meta_rl_envs.navigation import SPLITS

HORIZON = 500


@functools.lru_cache(maxsize=8)
def ml1_benchmark(task_name: str, benchmark_seed: int) -> Any:
    """The ``metaworld.ML1`` of ``task_name``, built once per process and seed."""
    if task_name not in metaworld.ML1.ENV_NAMES:
        raise ValueError(f"unknown ML1 task_name {task_name!r}; valid: {', '.join(metaworld.ML1.ENV_NAMES)}")
    return metaworld.ML1(task_name, seed=benchmark_seed)


@functools.lru_cache(maxsize=2)
def ml10_benchmark(benchmark_seed: int) -> Any:
    """The ``metaworld.ML10``, built once per process and seed."""
    return metaworld.ML10(seed=benchmark_seed)


class _MetaWorldEnv(gym.Env):
    """A Meta-World benchmark's tasks behind the task API (see the module docstring).

    ``benchmark`` is the shared Meta-World benchmark; ``metaworld_env`` the Meta-World env of the current
    task's skill.
    """

    metadata = {"render_modes": []}

    def __init__(self, benchmark: Any, name: str) -> None:
        self.benchmark = benchmark
        self._name = name
        self._classes = {**benchmark.train_classes, **benchmark.test_classes}
        self._skill_envs: dict[str, Any] = {}
        first = benchmark.train_tasks[0]
        self.metaworld_env = self._skill_env(first.env_name)
        self.metaworld_env.set_task(first)  # a valid state until a task is set
        self.observation_space = self.metaworld_env.observation_space
        self.action_space = self.metaworld_env.action_space
        self._task: Any = None
        self._succeeded = False

    def _skill_env(self, skill: str) -> Any:
        if skill not in self._skill_envs:
            self._skill_envs[skill] = self._classes[skill]()
        return self._skill_envs[skill]

    def sample_tasks(self, n: int, split: str = "train") -> list[Any]:
        """``n`` of the benchmark's ``split`` tasks, drawn with replacement from this env's ``np_random``."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        pool = self.benchmark.train_tasks if split == "train" else self.benchmark.test_tasks
        return [pool[i] for i in self.np_random.integers(len(pool), size=int(n))]

    def reset_task(self, task: Any) -> None:
        """Fix the task of the following episodes (None: draw a train task at every reset)."""
        if task is not None and getattr(task, "env_name", None) not in self._classes:
            raise ValueError(f"not a task of {self._name}: {task!r}")
        self._task = task

    set_task = reset_task

    def get_task(self) -> Any:
        return self._task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = self._task if self._task is not None else self.sample_tasks(1)[0]
        self.metaworld_env = self._skill_env(task.env_name)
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
        for env in self._skill_envs.values():
            env.close()


class MetaWorldML1Env(_MetaWorldEnv):
    """One ML1 skill (``MetaWorldML1-v0``).

    :param task_name: the ML1 skill, e.g. ``"reach-v3"``
    :param benchmark_seed: the seed of ``metaworld.ML1``, which fixes its train and test tasks
    """

    def __init__(self, task_name: str = "reach-v3", benchmark_seed: int = 0) -> None:
        self.task_name = task_name
        super().__init__(ml1_benchmark(task_name, benchmark_seed), f"ML1 {task_name!r}")

    @property
    def ml1(self) -> Any:
        """The shared ``metaworld.ML1`` (``benchmark``)."""
        return self.benchmark


class MetaWorldML10Env(_MetaWorldEnv):
    """ML10's ten train skills and five held-out test skills (``MetaWorldML10-v0``).

    :param benchmark_seed: the seed of ``metaworld.ML10``, which fixes its train and test tasks
    """

    def __init__(self, benchmark_seed: int = 0) -> None:
        super().__init__(ml10_benchmark(benchmark_seed), "ML10")
