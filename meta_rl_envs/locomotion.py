"""The MAML paper's locomotion task families on gymnasium's MuJoCo v5 HalfCheetah and Ant.

- ``HalfCheetahVel-v0``: run at a target velocity v* ~ U[0, 2]; reward -|v_x - v*| - 0.05 |a|^2.
- ``HalfCheetahDir-v0``: run forward or backward, d in {-1, +1}; reward d v_x - 0.05 |a|^2.
- ``AntVel-v0``: v* ~ U[0, 3]; reward -|v_x - v*| + 1 - 0.005 |a|^2 - contact + 0.05 (survival).
- ``AntDir-v0``: d in {-1, +1}; reward d v_x - 0.005 |a|^2 - contact + 0.05.

Horizon 200 (their registration's ``max_episode_steps``). The rewards are those of Finn et al. (2017) as
pytorch-maml-rl writes them; v_x is gymnasium's ``info["x_velocity"]`` (the torso's x displacement over
the frame time, left in ``info`` as gymnasium gives it); the Ant's contact cost is gymnasium's (5e-4 |clip
(cfrc_ext, -1, 1)|^2) and it terminates when unhealthy (torso height outside [0.2, 1]) as gymnasium's
does. Observations, dynamics and reset noise are gymnasium's v5 defaults.

Task API: ``sample_tasks(n, split="train"|"test")`` (the test split is another random stream of the same
distribution: a velocity family has no held-out range in the papers; a direction family has only its two
tasks, so both splits draw from them), ``reset_task(task)``, ``get_task()``. Without a task set, every
reset draws one. Needs the ``mujoco`` extra (``pip install "sb3-maml[mujoco]"``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

try:
    from gymnasium.envs.mujoco.ant_v5 import AntEnv
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
except ImportError as error:  # gymnasium's MuJoCo envs import mujoco at module level
    raise ImportError(f'the locomotion envs need MuJoCo: pip install "sb3-maml[mujoco]" ({error})') from error

from meta_rl_envs.navigation import SPLITS

_TEST_STREAM = 0x7E57  # the test split's generator: another stream of the same distribution

Task = dict[str, float]

# For mypy, the mixin below is the gymnasium env it is mixed into (np_random, reset, step); at run time it
# is a plain class ahead of the MuJoCo env in the MRO.
if TYPE_CHECKING:
    _MixinBase = gym.Env
else:
    _MixinBase = object


class _TaskFamily(_MixinBase):
    """The task API over one scalar task parameter, drawn by ``_draw(rng, n)``, and the episode loop
    around the MuJoCo env later in the MRO: its step, then the task's reward from ``_forward_reward``
    (the family's, ``_VelocityTask`` / ``_DirectionTask``) and ``_reward`` (the robot's,
    ``_HalfCheetahTask`` / ``_AntTask``, after this class in the MRO, so no stub here)."""

    task_key: str

    if TYPE_CHECKING:  # the family's and the robot's parts (see above), declared for mypy only

        def _draw(self, rng: np.random.Generator, n: int) -> np.ndarray: ...

        def _forward_reward(self, x_velocity: float) -> float: ...

        def _reward(self, forward: float, action: np.ndarray, info: dict) -> tuple[float, dict]: ...

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._task: Task | None = None
        self._current: Task | None = None

    def sample_tasks(self, n: int, split: str = "train") -> list[Task]:
        """``n`` tasks of ``split`` drawn from this env's ``np_random``."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        rng = self.np_random
        if split == "test":
            rng = np.random.default_rng([_TEST_STREAM, int(rng.integers(2**32))])
        return [{self.task_key: float(v)} for v in self._draw(rng, int(n))]

    def reset_task(self, task: Task | None) -> None:
        """Fix the task of the following episodes (None: draw one at every reset)."""
        if task is not None and (not isinstance(task, dict) or self.task_key not in task):
            raise ValueError(f"a task is a dict with key {self.task_key!r}, got {task!r}")
        self._task = None if task is None else {self.task_key: float(task[self.task_key])}

    set_task = reset_task

    def get_task(self) -> Task | None:
        return self._task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._current = self._task if self._task is not None else self.sample_tasks(1)[0]
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        reward, terms = self._reward(self._forward_reward(info["x_velocity"]), action, info)
        info.update(terms, task=dict(self._current))
        return obs, reward, terminated, truncated, info


class _VelocityTask(_TaskFamily):
    task_key = "velocity"
    max_velocity: float

    def _draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(0.0, self.max_velocity, size=n)

    def _forward_reward(self, x_velocity: float) -> float:
        assert self._current is not None  # reset draws the episode's task before any step
        return -abs(x_velocity - self._current["velocity"])


class _DirectionTask(_TaskFamily):
    task_key = "direction"

    def _draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return 2.0 * rng.integers(0, 2, size=n) - 1.0

    def _forward_reward(self, x_velocity: float) -> float:
        assert self._current is not None  # reset draws the episode's task before any step
        return self._current["direction"] * x_velocity


class _HalfCheetahTask(HalfCheetahEnv):
    CTRL_COST = 0.05

    def _reward(self, forward: float, action: np.ndarray, info: dict) -> tuple[float, dict]:
        ctrl = self.CTRL_COST * float(np.sum(np.square(action)))
        return forward - ctrl, {"reward_forward": forward, "reward_ctrl": -ctrl}


class _AntTask(AntEnv):
    CTRL_COST, SURVIVE = 0.005, 0.05
    forward_bonus = 0.0

    def _reward(self, forward: float, action: np.ndarray, info: dict) -> tuple[float, dict]:
        forward += self.forward_bonus
        ctrl = self.CTRL_COST * float(np.sum(np.square(action)))
        reward = forward - ctrl + info["reward_contact"] + self.SURVIVE
        return reward, {"reward_forward": forward, "reward_ctrl": -ctrl, "reward_survive": self.SURVIVE}


class HalfCheetahVelEnv(_VelocityTask, _HalfCheetahTask):
    """HalfCheetah at a target velocity in [0, 2] (see the module docstring)."""

    max_velocity = 2.0


class HalfCheetahDirEnv(_DirectionTask, _HalfCheetahTask):
    """HalfCheetah running forward (+1) or backward (-1)."""


class AntVelEnv(_VelocityTask, _AntTask):
    """Ant at a target velocity in [0, 3]; +1 on the forward term, as pytorch-maml-rl's."""

    max_velocity = 3.0
    forward_bonus = 1.0


class AntDirEnv(_DirectionTask, _AntTask):
    """Ant running forward (+1) or backward (-1)."""
