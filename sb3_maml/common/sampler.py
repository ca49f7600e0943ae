"""Collect exactly ``n_episodes`` complete episodes per task from a VecEnv, into padded [T, B] arrays.

Episodes are "jobs" (task, episode index) dealt to the VecEnv's slots in rounds: each round sets the
task of every slot, resets the VecEnv and steps the slots until each has finished one episode. A VecEnv
whose class offers ``step_subset(indices, actions)`` (``CarmlNavVecEnv`` does) steps only the slots
whose episode still runs; any other VecEnv steps all its envs (SB3 auto-resets the finished ones) and
the finished slots' later transitions are discarded, so no batch mixes in a second episode. Either way
only real transitions, those of running episodes, are counted (``StepHook``). The policy acts on every
slot at once (one batched call for all tasks: cheaper than regrouping the running ones). With as many
slots as jobs (``CarmlNavVecEnv(meta_batch_size * fast_batch_size)``) one round collects the whole
meta-batch. No subprocesses: nothing to hang.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_maml.common.iteration_seeds import PhaseSeeds
from sb3_maml.common.policies import MAMLPolicy

# Called once per vectorized step with its number of real transitions (slots whose episode ran) and
# the step's locals; returning False stops sampling.
StepHook = Callable[[int, dict[str, Any]], bool]

# Steps per episode allowed when the env declares no limit (no spec.max_episode_steps, no horizon).
DEFAULT_MAX_EPISODE_STEPS = 10_000


class _SubsetStepping(Protocol):
    """A VecEnv whose class offers ``step_subset`` (as ``CarmlNavVecEnv`` does)."""

    def step_subset(self, indices: Sequence[int] | np.ndarray, actions: np.ndarray) -> VecEnvStepReturn: ...


def episode_step_limit(env: VecEnv) -> int:
    """The most steps an episode of ``env`` can take: its ``spec.max_episode_steps``, its
    ``config.horizon`` or ``horizon`` (batched envs), else ``DEFAULT_MAX_EPISODE_STEPS``."""
    limits = []
    try:
        spec = env.get_attr("spec", indices=[0])[0]
        limits.append(getattr(spec, "max_episode_steps", None))
    except Exception:  # a VecEnv whose sub-envs have no spec
        pass
    base = env.unwrapped
    limits.append(getattr(getattr(base, "config", None), "horizon", None))
    limits.append(getattr(base, "horizon", None))
    known = [int(n) for n in limits if isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n > 0]
    return max(known) if known else DEFAULT_MAX_EPISODE_STEPS


@dataclass
class Episodes:
    """``n_episodes`` episodes for each of ``n_tasks`` tasks, padded to the longest (T) episode.

    Arrays are indexed [task, t, episode]; ``mask[m, t, b]`` is 1 where step t belongs to episode b.
    ``success`` and ``collision`` are NaN where the env's info has no ``is_success`` / ``collision``.
    """

    obs: np.ndarray  # [M, T, B, obs_dim] float32
    actions: np.ndarray  # [M, T, B, act_dim] float32 (unclipped samples of the Gaussian)
    rewards: np.ndarray  # [M, T, B] float32
    mask: np.ndarray  # [M, T, B] float32
    success: np.ndarray  # [M, B] float64
    collision: np.ndarray  # [M, B] float64
    # Where the time limit cut an episode (SB3's ``TimeLimit.truncated``) and the observation it was
    # cut at (``terminal_observation``): what a learned value baseline bootstraps from. None: unknown.
    truncated: np.ndarray | None = None  # [M, B] bool
    final_obs: np.ndarray | None = None  # [M, B, obs_dim] float32 (zeros where not truncated, unless the
    # sampler keeps every episode's last observation: ``keep_terminal_obs``)
    dropped: np.ndarray | None = None  # [M, B] bool, set by drop_nonfinite
    # Rows to pack each task's valid steps into, at least (``returns.process_episodes``): data-parallel
    # ranks agree on the meta-batch's largest count, so a task's batch has the shape one rank would give it.
    pack_rows: int = 0

    def drop_nonfinite(self) -> int:
        """Drop, in place, every episode with a non-finite reward or observation (or final observation)
        at one of its steps: its mask and data become 0 and its flags NaN, so no batch, baseline or rate
        sees it; a non-finite observation in padding (after an episode's end) is zeroed too, since padding
        rows are gathered with mask 0 and NaN * 0 is NaN. Returns how many were dropped (also marked in
        ``dropped``)."""
        valid = self.mask > 0
        flat_obs = self.obs.reshape(*self.mask.shape, -1)
        finite_obs = np.isfinite(flat_obs).all(-1)
        bad_step = valid & ~(np.isfinite(self.rewards) & finite_obs)
        bad = bad_step.any(axis=1)
        self.obs[~valid & ~finite_obs] = 0.0
        if self.final_obs is not None and self.truncated is not None:
            bad |= self.truncated & ~np.isfinite(self.final_obs.reshape(*bad.shape, -1)).all(-1)
        self.dropped = bad if self.dropped is None else self.dropped | bad
        if bad.any():
            steps = np.broadcast_to(bad[:, None, :], self.mask.shape)
            for array in (self.mask, self.rewards, self.obs, self.actions):
                array[steps] = 0.0
            self.success[bad] = np.nan
            self.collision[bad] = np.nan
            if self.truncated is not None:
                assert self.final_obs is not None  # the sampler records both or neither
                self.truncated[bad] = False
                self.final_obs[bad] = 0.0
        return int(bad.sum())

    @property
    def most_valid_steps(self) -> int:
        """The largest number of valid steps of any task (what its packed batch holds)."""
        return int(self.mask.reshape(self.mask.shape[0], -1).sum(1).max()) if self.mask.size else 0

    def padded_to(self, horizon: int) -> Episodes:
        """The same episodes padded with masked zero steps to ``horizon`` steps (T); self if T already is.
        Data-parallel ranks pad to the longest episode of the whole meta-batch, so every per-task array
        has the shape it has on one rank: a reduction over a padded axis adds the same elements in the
        same groups (SIMD loops split a row's length into blocks and a tail, and small matrix products
        pick their kernel by shape), whatever the world size."""
        extra = horizon - self.mask.shape[1]
        if extra < 0:
            raise ValueError(f"cannot pad {self.mask.shape[1]} steps to {horizon}")
        if extra == 0:
            return self

        def pad(array: np.ndarray) -> np.ndarray:
            return np.pad(array, [(0, 0), (0, extra)] + [(0, 0)] * (array.ndim - 2))

        return replace(
            self, obs=pad(self.obs), actions=pad(self.actions), rewards=pad(self.rewards), mask=pad(self.mask)
        )

    @property
    def returns(self) -> np.ndarray:
        """Undiscounted return of each episode, [M, B]."""
        return (self.rewards * self.mask).sum(axis=1)

    @property
    def lengths(self) -> np.ndarray:
        return self.mask.sum(axis=1).astype(np.int64)


@dataclass
class Round:
    """One sampling round: its first job (``start``), the [t, slot] step buffers, and per slot the
    episode's length, success and collision flags, whether it was truncated and its final observation."""

    start: int
    obs: np.ndarray  # [t, slot, obs_dim]
    actions: np.ndarray  # [t, slot, act_dim]
    rewards: np.ndarray  # [t, slot]
    lengths: np.ndarray  # [slot]
    success: np.ndarray  # [slot]
    collision: np.ndarray  # [slot]
    truncated: np.ndarray  # [slot] bool
    final_obs: np.ndarray  # [slot, obs_dim]


def _flag(info: dict[str, Any], key: str) -> float:
    return float(info[key]) if key in info else np.nan


class _StepBuffers:
    """Growable [t, slot, ...] float32 arrays of observations, actions and rewards."""

    def __init__(self, n_envs: int, obs_dim: int, act_shape: tuple[int, ...], capacity: int = 128) -> None:
        self.arrays = [
            np.empty((capacity, n_envs, obs_dim), dtype=np.float32),
            np.empty((capacity, n_envs, *act_shape), dtype=np.float32),
            np.empty((capacity, n_envs), dtype=np.float32),
        ]

    def row(self, t: int) -> list[np.ndarray]:
        if t == len(self.arrays[0]):
            self.arrays = [np.concatenate([a, np.empty_like(a)]) for a in self.arrays]
        return [a[t] for a in self.arrays]

    def view(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, actions, rewards = self.arrays
        return obs[:t], actions[:t], rewards[:t]


class TaskSampler:
    """Samples episodes of given tasks with given (per-task) actor parameters of a ``MAMLPolicy``.

    :param env: the VecEnv; its (unwrapped) envs offer ``reset_task`` (or ``set_task``)
    :param policy: the policy whose ``mean_log_std`` gives the action distribution
    :param max_episode_steps: an episode still running after this many steps raises ValueError (the
        env never ends it: sampling would hang); default ``episode_step_limit(env)``
    """

    def __init__(self, env: VecEnv, policy: MAMLPolicy, max_episode_steps: int | None = None) -> None:
        if not isinstance(env.action_space, spaces.Box):
            raise TypeError(f"the task sampler needs a Box action space, got {env.action_space}")
        self.env = env
        self.policy = policy
        self._low = env.action_space.low
        self._high = env.action_space.high
        self._set_task = "reset_task" if env.has_attr("reset_task") else "set_task"
        # Only the env's own class: a wrapper forwards attributes, and stepping the env under it would
        # skip the wrapper's step (VecNormalize, VecMonitor, ...).
        self._step_subset = callable(getattr(type(env), "step_subset", None))
        self._capacity = 128  # rows of the step buffers: the longest round seen so far
        self.max_episode_steps = episode_step_limit(env) if max_episode_steps is None else max_episode_steps
        # final_obs for every ended episode, not only the cut ones (an off-policy learner's last s').
        self.keep_terminal_obs = False

    def sample(
        self,
        tasks: Sequence[Any],
        params: th.Tensor,
        n_episodes: int,
        on_step: StepHook | None = None,
        seeds: PhaseSeeds | None = None,
    ) -> Episodes | None:
        """Collect ``n_episodes`` episodes per task; ``params`` is [P] (shared) or [len(tasks), P].

        A task of ``None`` leaves the env's current task alone. Returns None if ``on_step`` asked to
        stop (the meta-iteration is then abandoned). ``seeds``: each episode's env seed and action-noise
        generator (``episode_seeds``); None draws the noise from the global torch generator and leaves
        the env's generators as they are.
        """
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        n_envs = self.env.num_envs
        job_task = np.repeat(np.arange(len(tasks)), n_episodes)  # job j: episode j % n_episodes
        rounds = []
        for start in range(0, len(job_task), n_envs):
            result = self._run_round(start, tasks, job_task[start : start + n_envs], params, on_step, seeds)
            if result is None:
                return None
            rounds.append(result)
        return self.assemble(rounds, len(tasks), n_episodes)

    def _run_round(
        self,
        start: int,
        tasks: Sequence[Any],
        slot_task: np.ndarray,
        params: th.Tensor,
        on_step: StepHook | None,
        seeds: PhaseSeeds | None,
    ) -> Round | None:
        n_envs, n_jobs = self.env.num_envs, len(slot_task)
        # Idle slots (last round) repeat the last job's task; their transitions are discarded.
        slot_task = np.concatenate([slot_task, np.full(n_envs - n_jobs, slot_task[-1])])
        for i, m in enumerate(slot_task):
            if tasks[m] is not None:
                self.env.env_method(self._set_task, tasks[m], indices=[i])
        generators = None
        if seeds is not None:  # slot i runs job start + i (SB3's seed gives slot i seed + i)
            self.env.seed(seeds.env_seed + seeds.first_job + start)
            generators = seeds.noise_generators(start, n_jobs)
        obs = cast(np.ndarray, self.env.reset())  # array observations: the sampler reshapes them
        act_fn = self.actor(params, slot_task, generators)
        active = np.arange(n_envs) < n_jobs
        lengths = np.zeros(n_envs, dtype=np.int64)
        success = np.full(n_envs, np.nan)
        collision = np.full(n_envs, np.nan)
        truncated = np.zeros(n_envs, dtype=bool)
        final_obs = np.zeros((n_envs, obs.reshape(n_envs, -1).shape[1]), dtype=np.float32)
        # Preallocated [t, slot] buffers (doubled when an episode runs longer): the per-step path is
        # one policy forward, one clip, one env step and three row copies.
        buffers = _StepBuffers(n_envs, obs.reshape(n_envs, -1).shape[1], self._low.shape, self._capacity)
        clipped = np.empty((n_envs, *self._low.shape), dtype=np.float32)
        t = 0
        while active.any():
            if t >= self.max_episode_steps:
                raise ValueError(
                    f"the env never ended an episode within {self.max_episode_steps} steps; give it a time "
                    "limit (gymnasium's TimeLimit / max_episode_steps) so that every episode ends"
                )
            obs_row, act_row, rew_row = buffers.row(t)
            obs_row[...] = obs.reshape(n_envs, -1)
            # A non-finite observation (its episode is dropped later) is acted on as zeros, so the
            # policy's actions, hence the env's next step, stay finite.
            finite = np.isfinite(obs_row).all()
            actions = act_fn(obs_row if finite else np.where(np.isfinite(obs_row), obs_row, 0.0), act_row)
            np.clip(actions, self._low, self._high, out=clipped)
            n_real = int(active.sum())
            new_obs: VecEnvObs
            infos: list[dict[str, Any]] | dict[int, dict[str, Any]]  # by slot: all, or those that ended
            if self._step_subset:
                new_obs, rewards, dones, infos = self._step_live(obs, clipped, active)
            else:
                new_obs, rewards, dones, infos = self.env.step(clipped)
            rew_row[...] = rewards
            lengths += active
            finished = dones & active
            if finished.any():
                for i in np.flatnonzero(finished).tolist():
                    success[i] = _flag(infos[i], "is_success")
                    collision[i] = _flag(infos[i], "collision")
                    if "terminal_observation" in infos[i]:
                        cut = bool(infos[i].get("TimeLimit.truncated", False))
                        truncated[i] = cut
                        if cut or self.keep_terminal_obs:
                            final_obs[i] = np.reshape(infos[i]["terminal_observation"], -1)
                active &= ~dones
            t += 1
            if on_step is not None and on_step(n_real, locals()) is False:
                return None
            obs = cast(np.ndarray, new_obs)  # as from reset
        self._capacity = max(self._capacity, t)  # the next rounds' buffers need not grow
        return Round(start, *buffers.view(t), lengths, success, collision, truncated, final_obs)

    def _step_live(
        self, obs: np.ndarray, actions: np.ndarray, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[int, dict[str, Any]]]:
        """``step_subset`` on the running slots, as a full step's arrays: finished slots keep their last
        observation, reward 0, not done. Infos come by slot for the episodes that ended (the only ones
        read), so no per-slot Python work is done on steps where nothing ends."""
        live = np.flatnonzero(active)
        env = cast(_SubsetStepping, self.env)  # its class offers step_subset (checked in __init__)
        live_obs, live_rewards, live_dones, live_infos = env.step_subset(live, actions[live])
        new_obs = np.array(obs, copy=True)
        new_obs[live] = live_obs
        rewards = np.zeros(len(active), dtype=np.float32)
        rewards[live] = live_rewards
        dones = np.zeros(len(active), dtype=bool)
        dones[live] = live_dones
        infos = {int(live[j]): live_infos[j] for j in np.flatnonzero(live_dones)}
        return new_obs, rewards, dones, infos

    def actor(
        self, params: th.Tensor, slot_task: np.ndarray, generators: Sequence[th.Generator] | None = None
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """Sampling function (obs [n_envs, d], out [n_envs, A]) -> actions written into ``out``, under
        each slot's task parameters; slot i's noise from ``generators[i]`` (slots past the list, idle,
        get none), else from the global torch generator."""
        policy = self.policy
        dtype = next(policy.parameters()).dtype
        params = params.detach().to(dtype)
        if not th.isfinite(params).all():
            raise ValueError(
                "the sampler was given non-finite policy parameters (NaN/inf); nothing was stepped"
            )
        if params.dim() == 2:
            # Group slots by task (contiguous, equal runs in the usual layout) to batch all tasks.
            counts = np.bincount(slot_task)
            runs = counts[counts > 0]
            if np.all(np.diff(slot_task) >= 0) and np.all(runs == runs[0]):
                group_params = params[np.unique(slot_task)]
                group_size = int(runs[0])
            else:
                group_params, group_size = params[slot_task], 1
        else:
            group_params, group_size = params, None
        device = policy.device  # a property that walks the parameters: read once, not per step
        on_cpu = th.device(device).type == "cpu"
        # The parameters are fixed for the round: the mean function (weights sliced once), the std
        # and the noise buffer are prepared here, not at every step.
        mean_of = policy.mean_function(group_params)
        std = th.exp(group_params[..., policy.log_std_slice])
        if group_size is not None:
            std = std.repeat_interleave(group_size, 0)
        std = std.reshape(*std.shape[:-1], *self._low.shape)
        noise = th.empty(len(slot_task), *self._low.shape, dtype=dtype, device=device)
        seeded = None if generators is None else _SlotNoise(generators, noise.shape, dtype)

        @th.no_grad()
        def act(obs: np.ndarray, out: np.ndarray) -> np.ndarray:
            obs_t = th.from_numpy(obs).to(device=device, dtype=dtype)
            if group_size is not None:
                obs_t = obs_t.view(-1, group_size, obs_t.shape[-1])
            mean = mean_of(obs_t)
            if not th.isfinite(mean).all():
                raise ValueError(
                    "the policy gave non-finite action means on finite observations; not stepped"
                )
            if seeded is None:
                th.randn(noise.shape, out=noise)
            else:
                noise.copy_(seeded.next())
            noise.mul_(std)
            if on_cpu and dtype == th.float32:
                th.add(mean.reshape(noise.shape), noise, out=th.from_numpy(out))
            else:
                out[...] = (mean.reshape(noise.shape) + noise).cpu().numpy()
            return out

        return act

    @staticmethod
    def assemble(rounds: list[Round], n_tasks: int, n_episodes: int) -> Episodes:
        """The padded [task, t, episode] arrays of the rounds."""
        horizon = max(r.obs.shape[0] for r in rounds)
        obs_dim, act_dim = rounds[0].obs.shape[2:], rounds[0].actions.shape[2:]
        # Every (task, episode) column is written below, its steps past the round's end as zeros.
        obs = np.empty((n_tasks, horizon, n_episodes, *obs_dim), dtype=np.float32)
        actions = np.empty((n_tasks, horizon, n_episodes, *act_dim), dtype=np.float32)
        rewards = np.empty((n_tasks, horizon, n_episodes), dtype=np.float32)
        mask = np.empty((n_tasks, horizon, n_episodes), dtype=np.float32)
        success = np.full((n_tasks, n_episodes), np.nan)
        collision = np.full((n_tasks, n_episodes), np.nan)
        truncated = np.zeros((n_tasks, n_episodes), dtype=bool)
        final_obs = np.zeros((n_tasks, n_episodes, *obs_dim), dtype=np.float32)
        # Steps after an episode's end hold the next (discarded) episode's data: masked, never used.
        for r in rounds:
            start = r.start
            t_round, n_jobs = r.obs.shape[0], min(len(r.lengths), n_tasks * n_episodes - start)
            valid = (np.arange(t_round)[:, None] < r.lengths[None, :n_jobs]).astype(np.float32)  # [t, slot]
            columns = (
                (obs, r.obs),
                (actions, r.actions),
                # np.where, not a product: a non-finite reward after an episode's end must not leak in.
                (rewards, np.where(valid > 0, r.rewards[:, :n_jobs], 0.0).astype(np.float32)),
                (mask, valid),
            )
            # The round's jobs are consecutive: per task, a run of slots is a run of episodes.
            for task in range(start // n_episodes, (start + n_jobs - 1) // n_episodes + 1):
                first = max(start, task * n_episodes)
                last = min(start + n_jobs, (task + 1) * n_episodes)
                slots = slice(first - start, last - start)
                episodes = slice(first - task * n_episodes, last - task * n_episodes)
                for out, row in columns:
                    out[task, :t_round, episodes] = row[:, slots]
                    out[task, t_round:, episodes] = 0.0
                success[task, episodes] = r.success[slots]
                collision[task, episodes] = r.collision[slots]
                truncated[task, episodes] = r.truncated[slots]
                final_obs[task, episodes] = r.final_obs[slots]
        return Episodes(obs, actions, rewards, mask, success, collision, truncated, final_obs)


class _SlotNoise:
    """Standard normal noise [n_slots, *A] per step, slot i's from its own generator, drawn on the CPU
    in chunks of ``CHUNK`` steps (a draw per slot per chunk, not per step): the same numbers on any
    device and in any slot layout."""

    CHUNK = 64

    def __init__(self, generators: Sequence[th.Generator], shape: th.Size, dtype: th.dtype) -> None:
        self.generators = generators
        self.chunk = th.zeros(self.CHUNK, *shape, dtype=dtype)
        self.t = 0

    def next(self) -> th.Tensor:
        row = self.t % self.CHUNK
        if row == 0:
            shape, dtype = self.chunk[:, 0].shape, self.chunk.dtype
            draws = [th.randn(shape, generator=g, dtype=dtype) for g in self.generators]
            self.chunk[:, : len(draws)] = th.stack(draws, dim=1)
        self.t += 1
        return self.chunk[row]
