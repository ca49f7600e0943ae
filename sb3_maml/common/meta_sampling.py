"""What every meta-iteration and every adaptation of a meta-learner share, apart from its outer step: the
env and its task sampler, the meta-batch's tasks (drawn on rank 0 and sent to all), one sampling phase on
this rank's block of tasks, episode processing with the model's baselines, the iteration's statistics, the
model's torch-thread setting and the env it adapts or is evaluated in."""

from __future__ import annotations

import contextlib
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.common.batch import Batch, process_episodes
from sb3_maml.common.distributed import Ranks
from sb3_maml.common.env_util import check_meta_env, vec_has
from sb3_maml.common.iteration_log import episode_means
from sb3_maml.common.iteration_seeds import IterationSeeds
from sb3_maml.common.policies import MAMLPolicy
from sb3_maml.common.sampler import Episodes, TaskSampler
from sb3_maml.common.seeding import SeedingMixin
from sb3_maml.common.value_baseline import ValueBaseline


class MetaSamplingMixin(SeedingMixin):
    """Sampling and bookkeeping for an SB3 meta-learner whose attributes are MAML's (below)."""

    policy: MAMLPolicy
    _ranks: Ranks
    _sampler: TaskSampler | None
    _nonfinite_episodes: int
    _warned_task_generator: bool
    value_baseline: ValueBaseline | None
    meta_batch_size: int
    fast_batch_size: int
    gamma: float
    gae_lambda: float
    normalize_advantages: bool
    baseline: str
    valid_baseline: str | None
    torch_threads: int | None

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        check_meta_env(env)
        super().set_env(env, force_reset)
        self._sampler = None

    def _get_sampler(self) -> TaskSampler:
        if self.env is None:
            name = type(self).__name__
            raise ValueError(f"this {name} model has no env: pass one to {name}.load(..., env=) or set_env()")
        self._apply_pending_seed()
        if self._sampler is None or self._sampler.env is not self.env:
            self._sampler = TaskSampler(self.env, self.policy)
        return self._sampler

    def sample_tasks(self, n: int) -> list[Any]:
        """``n`` training tasks from the env's task distribution (drawn by its first sub-env)."""
        return list(self._get_sampler().env.env_method("sample_tasks", n, indices=[0])[0])

    def _baselines(self) -> tuple[str, str]:
        """(inner, validation) baseline names."""
        return self.baseline, self.baseline if self.valid_baseline is None else self.valid_baseline

    def process_episodes(self, episodes: Episodes, valid: bool = False) -> Batch:
        """Baseline, GAE advantages and packing with this model's settings (``valid``: with the
        validation episodes' baseline). Episodes with a non-finite reward or observation are dropped
        first (counted in ``rollout/nonfinite_episodes``)."""
        self._nonfinite_episodes += episodes.drop_nonfinite()
        dtype = next(self.policy.parameters()).dtype
        return process_episodes(
            episodes,
            self.gamma,
            self.gae_lambda,
            self.normalize_advantages,
            dtype=dtype,
            device=self.device,
            value_fn=self.value_baseline if self._baselines()[valid] == "value_net" else None,
        )

    def _step_hook(self, callback: BaseCallback) -> Callable[[int, dict[str, Any]], bool]:
        def on_step(n_real: int, locals_: dict[str, Any]) -> bool:
            self.num_timesteps += n_real  # real transitions only (DESIGN: no filler steps)
            callback.update_locals(locals_)
            return callback.on_step()

        return on_step

    def _draw_tasks(self, seeds: IterationSeeds) -> list[Any]:
        """The meta-batch's tasks, drawn by sub-env 0 from the iteration's task generator (where the
        env lets its generator be set) on rank 0, and sent to every rank."""
        tasks = None
        if self._ranks.is_main:
            env = self._get_sampler().env
            try:
                env.set_attr("np_random", seeds.task_generator(), indices=[0])
            except (AttributeError, NotImplementedError, TypeError) as error:
                if not self._warned_task_generator:
                    warnings.warn(
                        f"{type(self).__name__}: cannot set the env's np_random ({error}); tasks come from "
                        "its own generator, so they may depend on how many slots each rank has",
                        stacklevel=2,
                    )
                    self._warned_task_generator = True
            tasks = self.sample_tasks(self.meta_batch_size)
        return self._ranks.broadcast_object(tasks)

    def _sample_phase(
        self, sampler: TaskSampler, tasks: list[Any], params: th.Tensor, on_step: Any, seeds: Any
    ) -> Episodes | None:
        """One sampling phase on this rank's tasks; then ``num_timesteps`` counts every rank's
        transitions, and None (stop) on all ranks if rank 0's callbacks stopped training. A phase they
        stopped counts rank 0's transitions only, the ones its callbacks saw (the other ranks, which run
        no callbacks, learn of the stop when the phase ends)."""
        at_start, ranks = self.num_timesteps, self._ranks
        episodes = sampler.sample(tasks, params, self.fast_batch_size, on_step, seeds)
        local = self.num_timesteps - at_start
        n_total, n_stopped, n_main = ranks.sums([local, episodes is None, local if ranks.is_main else 0])
        self.num_timesteps = at_start + int(n_main if n_stopped else n_total)
        if n_stopped:
            return None
        assert episodes is not None  # a stopped phase on this rank counts in n_stopped
        if ranks.world_size > 1:
            # Every rank pads to the meta-batch's longest episode and packs to its largest task (after
            # dropping non-finite episodes, as one rank would): the shapes one rank would have, so each
            # task's arithmetic is the same at any world size.
            self._nonfinite_episodes += episodes.drop_nonfinite()
            horizon, rows = ranks.maxima([episodes.mask.shape[1], episodes.most_valid_steps])
            episodes = episodes.padded_to(horizon)
            episodes.pack_rows = rows
        return episodes

    def _record_iteration(self, before: Episodes, after: Episodes, timings: dict[str, float]) -> None:
        (dropped,) = self._ranks.sums([self._nonfinite_episodes])
        self._nonfinite_episodes = 0
        self.logger.record("rollout/nonfinite_episodes", int(dropped))
        if dropped:
            warnings.warn(
                f"{type(self).__name__}: dropped {int(dropped)} episodes with non-finite rewards or "
                "observations this meta-iteration",
                stacklevel=3,
            )
        means = episode_means(self._ranks, before, after)
        for name, value in means.items():
            if not (np.isnan(value) and name.startswith(("meta/success", "meta/collision"))):
                self.logger.record(name, value)
        for name, seconds in timings.items():
            self.logger.record(f"time/{name}_s", seconds)
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/iterations", self._n_updates, exclude="tensorboard")
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")

    def _broadcast_parameters(self) -> None:
        """Rank 0's policy (and value net) and episode seed on every rank, so that all ranks start from the
        same model and draw the same tasks (a collective: ``learn`` runs it on every rank)."""
        if self._ranks.world_size == 1:
            return
        self._episode_seed = int(self._ranks.broadcast_object(self._episode_seed))
        with th.no_grad():
            for tensor in self.policy.state_dict().values():
                tensor.copy_(self._ranks.broadcast(tensor))

    @contextlib.contextmanager
    def using_torch_threads(self) -> Iterator[None]:
        """Run the block on ``torch_threads`` torch threads (restored afterwards, also on errors); used by
        ``learn``, ``adapt`` and ``evaluate_adaptation``, so their figures do not depend on the caller's
        thread setting. ``torch_threads=None`` leaves torch's setting alone."""
        before = th.get_num_threads()
        if self.torch_threads is not None:
            th.set_num_threads(self.torch_threads)
        try:
            yield
        finally:
            th.set_num_threads(before)

    def _adaptation_env(self, task_or_env: Any) -> tuple[VecEnv, list[Any]]:
        if isinstance(task_or_env, (gym.Env, VecEnv)):
            env = self._wrap_env(task_or_env, self.verbose)
            self._check_spaces(env)
            if vec_has(env, "get_task") and any(task is None for task in env.env_method("get_task")):
                raise ValueError(
                    "adapt(env): the env has no task set (get_task() is None), so every reset would "
                    "draw a new task; set one first with env.reset_task(task), or pass the task itself"
                )
            return env, [None]
        return self._get_sampler().env, [task_or_env]

    def _check_spaces(self, env: VecEnv) -> None:
        for name in ("observation_space", "action_space"):
            if getattr(env, name) != getattr(self, name):
                raise ValueError(
                    f"the env's {name} {getattr(env, name)} differs from the model's {getattr(self, name)}"
                )

    def evaluation_env(self, env: GymEnv | None = None) -> VecEnv:
        """The VecEnv to evaluate in: ``env`` wrapped if given (its spaces must equal the model's), else
        the model's env."""
        if env is not None:
            check_meta_env(env)
            vec_env = self._wrap_env(env, self.verbose)
            self._check_spaces(vec_env)
            return vec_env
        return self._get_sampler().env
