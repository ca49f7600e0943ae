"""`CarmlNavVectorEnv`: the gymnasium `VectorEnv` entry point of CarmlNav-v0.

``gym.make_vec("CarmlNav-v0", num_envs=N)`` (``vectorization_mode="vector_entry_point"``, the default
for this id) returns this class: the same `NavBatch` as `CarmlNavVecEnv`, with gymnasium's vector API
(info dicts of arrays, next-step autoreset: the step after an episode ends resets that sub-env,
ignores its action and returns reward 0). SB3 users want `CarmlNavVecEnv` instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from carml_envs.batch import NavBatch, action_space, observation_space
from carml_envs.config import NavConfig
from carml_envs.tasks import NavTask, check_task, sample_tasks


class CarmlNavVectorEnv(VectorEnv):
    """``num_envs`` CarmlNav worlds as a gymnasium `VectorEnv`; kwargs are `NavConfig` fields.

    ``max_episode_steps`` (passed by `gymnasium.make_vec` from the registration) sets the horizon
    unless ``horizon`` is given. ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``;
    ``reset(options={"tasks": [...]})`` sets one task per sub-env (None: a fresh task per episode).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        if max_episode_steps is not None and "horizon" not in kwargs:
            kwargs["horizon"] = max_episode_steps
        self.config = NavConfig.from_kwargs(**kwargs)
        self._batch = NavBatch(num_envs, self.config)
        self.num_envs = self._batch.n
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        self._fixed: list[NavTask | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def set_tasks(self, tasks: list[NavTask | None]) -> None:
        """One task per sub-env, used from the next reset of each (None: fresh task per episode)."""
        if len(tasks) != self.num_envs:
            raise ValueError(f"need {self.num_envs} tasks, one per sub-env, got {len(tasks)}")
        for task in tasks:
            if task is not None:
                check_task(task, self.config)
        self._fixed = list(tasks)

    def sample_tasks(self, n: int, split: str = "train") -> list[NavTask]:
        """``n`` tasks of ``split`` drawn from sub-env 0's generator."""
        return sample_tasks(n, split, self._rngs[0], self.config)

    def _load(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        for i in idx.tolist():
            task = self._fixed[i] or sample_tasks(1, "train", self._rngs[i], self.config)[0]
            self._batch.load(i, task)
        return self._batch.observe(idx)

    def _infos(self, success: np.ndarray, collision: np.ndarray, dist: np.ndarray, clear: np.ndarray) -> dict:
        mask = np.ones(self.num_envs, dtype=bool)
        values = {"is_success": success, "collision": collision, "dist_to_goal": dist, "clearance": clear}
        return {**values, **{f"_{k}": mask for k in values}}

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            seeds = (
                [seed + i for i in range(self.num_envs)] if isinstance(seed, int | np.integer) else list(seed)
            )
            if len(seeds) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
            self._rngs = [
                rng if s is None else seeding.np_random(s)[0]
                for rng, s in zip(self._rngs, seeds, strict=True)
            ]
        if options and "tasks" in options:
            self.set_tasks(options["tasks"])
        obs, clear = self._load(np.arange(self.num_envs))
        self._autoreset[:] = False
        false = np.zeros(self.num_envs, dtype=bool)
        return obs, self._infos(false, false, self._batch.dist_to_goal.copy(), clear)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        res = self._batch.step(actions)
        obs, reward = res.obs, res.reward
        terminated, truncated = res.terminated, res.truncated
        dist, clear = res.dist_to_goal, res.clearance
        restart = np.flatnonzero(self._autoreset)
        if restart.size:
            obs[restart], clear[restart] = self._load(restart)
            dist[restart] = self._batch.dist_to_goal[restart]
            for arr in (reward, terminated, truncated, res.success, res.collision):
                arr[restart] = 0
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, self._infos(res.success, res.collision, dist, clear)
