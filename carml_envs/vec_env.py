"""`CarmlNavVecEnv`: an SB3 `VecEnv` of N CarmlNav worlds stepped in one batched numpy call.

It holds no per-env gym objects: sub-env ``i`` is a row of a `NavBatch` plus its own random generator,
and `env_method` / `get_attr` reach it through a small `SubEnv` view offering the task API. Transitions
equal those of N `CarmlNavEnv` with the same seeds (``seed(s)`` seeds sub-env ``i`` with ``s + i``) and
tasks, including SB3's auto-reset (``terminal_observation``, ``TimeLimit.truncated``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from carml_envs.batch import NavBatch, action_space, observation_space
from carml_envs.config import NavConfig
from carml_envs.tasks import NavTask, check_task, sample_tasks

if TYPE_CHECKING:
    from carml_envs.rendering import NavRenderer


class SubEnv:
    """Sub-env ``index`` of a `CarmlNavVecEnv`: the single env's task API and attributes."""

    def __init__(self, vec: CarmlNavVecEnv, index: int) -> None:
        self._vec, self._index = vec, index

    @property
    def np_random(self) -> np.random.Generator:
        return self._vec._rngs[self._index]

    @np_random.setter
    def np_random(self, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"np_random must be a numpy Generator, got {type(rng).__name__}")
        self._vec._rngs[self._index] = rng

    @property
    def config(self) -> NavConfig:
        return self._vec.config

    @property
    def render_mode(self) -> str | None:
        return self._vec._render_mode

    @property
    def observation_space(self) -> spaces.Box:
        return self._vec.observation_space

    @property
    def action_space(self) -> spaces.Box:
        return self._vec.action_space

    @property
    def unwrapped(self) -> SubEnv:
        return self

    def sample_tasks(self, n: int, split: str = "train") -> list[NavTask]:
        """``n`` tasks of ``split``, drawn from this sub-env's generator."""
        return sample_tasks(n, split, self.np_random, self._vec.config)

    def reset_task(self, task: NavTask | None) -> None:
        """Use ``task`` for every later reset of this sub-env (``None``: a fresh task per reset)."""
        if task is not None:
            check_task(task, self._vec.config)
        self._vec._fixed[self._index] = task

    set_task = reset_task

    def get_task(self) -> NavTask | None:
        """The task set by `reset_task`, else the current episode's task."""
        fixed = self._vec._fixed[self._index]
        return fixed if fixed is not None else self._vec._batch.tasks[self._index]

    def render(self) -> np.ndarray | None:
        return self._vec._render_one(self._index)


class CarmlNavVecEnv(VecEnv):
    """N CarmlNav worlds as one SB3 `VecEnv`; ``kwargs`` are `NavConfig` fields (as for `CarmlNavEnv`).

    The horizon is enforced here (``config.horizon``): a truncated episode reports
    ``info["TimeLimit.truncated"] = True``. Task API: ``env_method("reset_task", task, indices=[i])``,
    ``env_method("sample_tasks", n, indices=[i])``, ``env_method("get_task")``, or the batch helpers
    `sample_tasks` / `set_tasks` below.
    """

    observation_space: spaces.Box
    action_space: spaces.Box

    def __init__(self, n_envs: int, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'rgb_array' (SB3 tiles it)")
        self.config = NavConfig.from_kwargs(**kwargs)
        self._batch = NavBatch(n_envs, self.config)
        self._render_mode = render_mode
        self._rngs = [seeding.np_random()[0] for _ in range(self._batch.n)]
        self._fixed: list[NavTask | None] = [None] * self._batch.n
        self._views = [SubEnv(self, i) for i in range(self._batch.n)]
        self._renderer: NavRenderer | None = None
        self._actions = np.zeros((self._batch.n, 2))
        super().__init__(self._batch.n, observation_space(self.config), action_space())

    # -- task helpers -------------------------------------------------------------------------------
    def sample_tasks(self, n: int, split: str = "train") -> list[NavTask]:
        """``n`` tasks of ``split`` drawn from sub-env 0's generator."""
        return self._views[0].sample_tasks(n, split)

    def set_tasks(self, tasks: Sequence[NavTask | None]) -> None:
        """Set one task per sub-env (``len(tasks) == num_envs``); applies from the next reset."""
        if len(tasks) != self.num_envs:
            raise ValueError(f"need {self.num_envs} tasks, one per sub-env, got {len(tasks)}")
        for view, task in zip(self._views, tasks, strict=True):
            view.reset_task(task)

    def _next_task(self, i: int) -> NavTask:
        fixed = self._fixed[i]
        return fixed if fixed is not None else sample_tasks(1, "train", self._rngs[i], self.config)[0]

    # -- VecEnv API ---------------------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        for i in range(self.num_envs):
            if self._seeds[i] is not None:
                self._rngs[i] = seeding.np_random(self._seeds[i])[0]
            if "task" in self._options[i]:
                self._views[i].reset_task(self._options[i]["task"])
            self._batch.load(i, self._next_task(i))
        obs, clear = self._batch.observe(np.arange(self.num_envs))
        dist = self._batch.dist_to_goal
        self.reset_infos = [
            {"is_success": False, "collision": False, "dist_to_goal": d, "clearance": c}
            for d, c in zip(dist.tolist(), clear.tolist(), strict=True)
        ]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        return self._step_rows(None, self._actions)

    def step_subset(self, indices: Sequence[int] | np.ndarray, actions: np.ndarray) -> VecEnvStepReturn:
        """Step only sub-envs ``indices`` with ``actions[len(indices), 2]``, the others stay where they
        are: (obs, rewards, dones, infos) of those sub-envs, auto-reset as ``step``. A sampler that
        collects one episode per sub-env steps only the episodes still running (``sb3_maml``'s does)."""
        rows = np.asarray(indices, dtype=np.int64)
        if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= self.num_envs)):
            raise ValueError(f"indices must be sub-env indices in [0, {self.num_envs}), got {indices!r}")
        if np.unique(rows).size != rows.size:
            raise ValueError("indices must not repeat a sub-env")
        return self._step_rows(rows, actions)

    def _step_rows(self, rows: np.ndarray | None, actions: np.ndarray) -> VecEnvStepReturn:
        res = self._batch.step(actions, rows)
        ids = np.arange(self.num_envs) if rows is None else rows
        dones = res.terminated | res.truncated
        obs = res.obs
        infos = [
            {"is_success": s, "collision": c, "dist_to_goal": d, "clearance": cl, "TimeLimit.truncated": t}
            for s, c, d, cl, t in zip(
                res.success.tolist(),
                res.collision.tolist(),
                res.dist_to_goal.tolist(),
                res.clearance.tolist(),
                res.truncated.tolist(),
                strict=True,
            )
        ]
        done_pos = np.flatnonzero(dones)
        if done_pos.size:
            done_idx = ids[done_pos]
            for j, i in zip(done_pos.tolist(), done_idx.tolist(), strict=True):
                infos[j]["terminal_observation"] = obs[j].copy()
                self._batch.load(i, self._next_task(i))
            reset_obs, clear = self._batch.observe(done_idx)
            obs[done_pos] = reset_obs
            dist = self._batch.dist_to_goal[done_idx]
            for i, d, c in zip(done_idx.tolist(), dist.tolist(), clear.tolist(), strict=True):
                self.reset_infos[i] = {
                    "is_success": False,
                    "collision": False,
                    "dist_to_goal": d,
                    "clearance": c,
                }
        return obs, res.reward.astype(np.float32), dones, infos

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self._views[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for i in self._indices(indices):
            setattr(self._views[i], attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        return [
            getattr(self._views[i], method_name)(*method_args, **method_kwargs)
            for i in self._indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self._render_one(i) for i in range(self.num_envs)]

    def _render_one(self, i: int) -> np.ndarray | None:
        if self._render_mode is None:
            return None
        from carml_envs.rendering import NavRenderer

        if self._renderer is None:
            self._renderer = NavRenderer(self.config, human=False)
        return self._renderer.draw(self._batch, i)


def batched_vec_env(env_fns: Sequence[Callable[[], gym.Env]], **vec_env_kwargs: Any) -> VecEnv:
    """SB3's ``vec_env_cls`` for CarmlNav: one `CarmlNavVecEnv` in place of a list of single envs.

    `CarmlNavEnv` names it as its ``sb3_vec_env_cls``, so ``sb3_maml`` and ``carml_tools.zoo`` batch
    CarmlNav ids without knowing this package. One factory is called to read the env's kwargs (the
    registration's and ``gym.make``'s) and, when ``make_vec_env`` wrapped it in a ``Monitor``, that
    monitor's file and info keywords (the batch then gets a ``VecMonitor`` writing there); then it is
    closed. An env with other wrappers on top of the ``Monitor``, or that is not a `CarmlNavEnv`, goes to
    ``DummyVecEnv`` as usual, wrappers and all.
    """
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    if not env_fns:
        raise ValueError("batched_vec_env needs at least one env factory")
    probe = env_fns[0]()
    base, spec = probe.unwrapped, probe.unwrapped.spec
    plain = _only_standard_wrappers(probe.env if isinstance(probe, Monitor) else probe)
    # An env that names this function its batching is a CarmlNavEnv (asked so, not by isinstance, so that
    # this module need not import nav_env, which imports it).
    declared = getattr(base, "sb3_vec_env_cls", None) is batched_vec_env
    if not declared or spec is None or not plain:
        return DummyVecEnv([lambda: probe, *env_fns[1:]], **vec_env_kwargs)
    kwargs = dict(spec.kwargs)
    # gym.make's TimeLimit (whose limit only the outer spec carries) cuts episodes at max_episode_steps:
    # the batched env's horizon must not run past it.
    limit = getattr(probe.spec, "max_episode_steps", None)
    if limit is not None:
        kwargs["horizon"] = min(int(kwargs.get("horizon", limit)), int(limit))
    monitor = probe if isinstance(probe, Monitor) else None
    writer = None if monitor is None else monitor.results_writer
    filename = writer.file_handler.name if writer is not None else None
    probe.close()
    venv = CarmlNavVecEnv(len(env_fns), **kwargs)
    if monitor is None:
        return venv
    return VecMonitor(venv, filename=filename, info_keywords=monitor.info_keywords)


def _only_standard_wrappers(env: gym.Env) -> bool:
    """Whether ``env`` is wrapped by nothing but what ``gym.make`` adds (time limit, order and passive
    checkers), which the batched env reproduces."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    while isinstance(env, gym.Wrapper):
        if not isinstance(env, (TimeLimit, OrderEnforcing, PassiveEnvChecker)):
            return False
        env = env.env
    return True
