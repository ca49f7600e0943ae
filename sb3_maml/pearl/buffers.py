"""One replay buffer per training task, as PEARL keeps them: the RL buffers hold every transition of a
task, the encoder's hold only the task's most recent collection (PEARL samples context from recent data,
so that it matches the current policy's). Rows are drawn uniformly within a task, every task of a batch
at once."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th


class TaskSamples(NamedTuple):
    """Transitions of T tasks, N rows each: observations [T, N, obs_dim], actions [T, N, act_dim] (scaled
    to [-1, 1], as SB3's SAC stores them), rewards [T, N, 1], next observations, dones [T, N, 1] (1 where
    the episode terminated: a time limit's cut is no termination)."""

    observations: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor


FIELDS = TaskSamples._fields


class TaskReplayBuffers:
    """``n_tasks`` circular buffers of ``capacity`` transitions each, in one array per field.

    :param n_tasks: number of tasks (buffers)
    :param capacity: transitions each buffer keeps (the oldest are overwritten)
    :param obs_dim: flat observation size
    :param act_dim: flat action size
    """

    def __init__(self, n_tasks: int, capacity: int, obs_dim: int, act_dim: int) -> None:
        if n_tasks < 1 or capacity < 1:
            raise ValueError(f"need n_tasks >= 1 and capacity >= 1, got {n_tasks} and {capacity}")
        self.n_tasks, self.capacity, self.obs_dim, self.act_dim = n_tasks, capacity, obs_dim, act_dim
        self._allocate()

    def _allocate(self) -> None:
        widths = {"observations": self.obs_dim, "actions": self.act_dim, "rewards": 1,
                  "next_observations": self.obs_dim, "dones": 1}  # fmt: skip
        # np.zeros: pages are touched only as rows are written, so a large capacity costs what is used.
        self.arrays = {f: np.zeros((self.n_tasks, self.capacity, widths[f]), np.float32) for f in FIELDS}
        self.pos = np.zeros(self.n_tasks, dtype=np.int64)
        self.sizes = np.zeros(self.n_tasks, dtype=np.int64)

    def add(self, task: int, **rows: np.ndarray) -> None:
        """Append rows (each field [n, width] or [n]) to task ``task``'s buffer."""
        if set(rows) != set(FIELDS):
            raise ValueError(f"add needs exactly the fields {FIELDS}, got {sorted(rows)}")
        n = len(rows["observations"])
        index = (self.pos[task] + np.arange(n)) % self.capacity
        for name in FIELDS:
            self.arrays[name][task, index] = np.asarray(rows[name], np.float32).reshape(n, -1)
        self.pos[task] = (self.pos[task] + n) % self.capacity
        self.sizes[task] = min(self.capacity, self.sizes[task] + n)

    def clear(self, task: int) -> None:
        """Forget task ``task``'s transitions (the encoder's buffer before each new collection)."""
        self.pos[task] = 0
        self.sizes[task] = 0

    def sample(self, tasks: np.ndarray, n: int, device: th.device | str = "cpu") -> TaskSamples:
        """``n`` rows drawn uniformly (with replacement) from each task's buffer, numpy's global generator."""
        tasks = np.asarray(tasks, dtype=np.int64)
        sizes = self.sizes[tasks]
        if (sizes == 0).any():
            raise ValueError(f"cannot sample from the empty buffers of tasks {tasks[sizes == 0].tolist()}")
        rows = (np.random.random_sample((len(tasks), n)) * sizes[:, None]).astype(np.int64)
        picked = [th.as_tensor(self.arrays[f][tasks[:, None], rows], device=device) for f in FIELDS]
        return TaskSamples(*picked)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled with only the rows in use (a buffer of 10^6 rows per task holding 10^4 saves 10^4)."""
        used = int(self.sizes.max(initial=0))
        state = self.__dict__.copy()
        state["arrays"] = {f: a[:, :used].copy() for f, a in self.arrays.items()}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        arrays = state.pop("arrays")
        self.__dict__.update(state)
        self._allocate_keeping(arrays)

    def _allocate_keeping(self, arrays: dict[str, np.ndarray]) -> None:
        pos, sizes = self.pos, self.sizes
        self._allocate()
        self.pos, self.sizes = pos, sizes
        for name, saved in arrays.items():
            self.arrays[name][:, : saved.shape[1]] = saved
