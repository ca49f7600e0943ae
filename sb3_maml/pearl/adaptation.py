"""PEARL's rollouts and test-time inference: a sampler whose actor reads z, the posterior path over
fresh context episodes (posterior sampling), and the adapted policy that acts on the inferred z."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.common.adaptation import FixedPolicy
from sb3_maml.common.sampler import Episodes, StepHook, TaskSampler
from sb3_maml.pearl.buffers import TaskSamples
from sb3_maml.pearl.policies import PEARLPolicy


def context_rows(batch: TaskSamples, use_next_obs: bool, context_obs: list[int] | None = None) -> th.Tensor:
    """The encoder's input [T, N, context_dim]: (s, a, r[, s']) of each transition, s and s' cut to the
    entries ``context_obs`` (all: None)."""
    obs, next_obs = batch.observations, batch.next_observations
    if context_obs is not None:
        obs, next_obs = obs[..., context_obs], next_obs[..., context_obs]
    parts = [obs, batch.actions, batch.rewards]
    if use_next_obs:
        parts.append(next_obs)
    return th.cat(parts, dim=-1)


class LatentSampler(TaskSampler):
    """The task sampler with SAC's squashed Gaussian actor on (obs, z): ``params`` are the tasks' z
    [n_tasks, d]; actions are sampled, as in training's collection (deterministic scoring acts through
    ``PosteriorPolicy`` or the evaluation CLI). It keeps every episode's last observation, the s' of its last
    transition."""

    policy: PEARLPolicy  # type: ignore[assignment]

    def __init__(self, env: VecEnv, policy: PEARLPolicy) -> None:
        super().__init__(env, policy)  # type: ignore[arg-type]
        self.keep_terminal_obs = True

    def actor(
        self, params: th.Tensor, slot_task: np.ndarray, generators: Sequence[th.Generator] | None = None
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        policy = self.policy
        if generators is not None:
            raise ValueError(
                "PEARL's sampler draws its noise from torch's global generator; pass no generators"
            )
        if not th.isfinite(params).all():
            raise ValueError("the sampler was given a non-finite z (NaN/inf); nothing was stepped")
        z = params.detach().to(policy.device, th.float32)
        z = z[th.as_tensor(slot_task)] if z.dim() == 2 else z.expand(len(slot_task), -1)
        low = th.as_tensor(self._low, device=policy.device)
        span = th.as_tensor(self._high - self._low, device=policy.device)

        @th.no_grad()
        def act(obs: np.ndarray, out: np.ndarray) -> np.ndarray:
            obs_t = th.as_tensor(obs, dtype=th.float32, device=policy.device)
            mean, log_std, _ = policy.actor.get_action_dist_params(th.cat([obs_t, z], dim=1))
            # SAC's squashed Gaussian, its noise from torch's global generator (PEARL seeds that, and
            # passes the sampler no per-episode generators)
            scaled = th.tanh(mean + log_std.exp() * th.randn_like(mean))
            out[...] = (low + 0.5 * (scaled + 1.0) * span).reshape(out.shape).cpu().numpy()
            return out

        return act

    def stream(
        self,
        tasks: Sequence[Any],
        n_steps: int,
        next_z: Callable[[int, int], th.Tensor],
        on_episode: Callable[[int, dict[str, np.ndarray]], None] | None = None,
        on_step: StepHook | None = None,
    ) -> Streamed | None:
        """Whole episodes on each task until it has ``n_steps`` transitions, slot i holding ``tasks[i]``
        and starting its next episode as soon as one ends (the env's auto-reset), so no slot waits for the
        others: SAC's way of stepping. Episode j of task i acts on ``next_z(i, j)`` (a [d] tensor, asked
        when the episode starts); ``on_episode(i, rows)`` sees each episode's replay rows when it ends,
        before the next z is asked. None if ``on_step`` stopped it."""
        n_envs, n_tasks = self.env.num_envs, len(tasks)
        if n_tasks > n_envs:
            raise ValueError(f"stream needs one env slot per task: {n_tasks} tasks, {n_envs} slots")
        for i, task in enumerate(tasks):
            if task is not None:
                self.env.env_method(self._set_task, task, indices=[i])
        obs = np.asarray(self.env.reset(), dtype=np.float32).reshape(n_envs, -1)
        out = Streamed(rows=[[] for _ in range(n_tasks)])
        steps = np.zeros(n_envs, dtype=np.int64)
        active = np.arange(n_envs) < n_tasks
        active &= n_steps > 0
        episode = np.zeros(n_envs, dtype=np.int64)
        z = th.zeros(n_envs, self.policy.latent_dim)
        for i in np.flatnonzero(active).tolist():
            z[i] = next_z(i, 0)
        act = self.actor(z, np.arange(n_envs))
        trace: list[list[tuple[np.ndarray, np.ndarray, float]]] = [[] for _ in range(n_envs)]
        actions = np.empty((n_envs, *self._low.shape), dtype=np.float32)
        while active.any():
            act(obs, actions)
            clipped = np.clip(actions, self._low, self._high)
            infos: dict[int, dict[str, Any]] | list[dict[str, Any]]  # by slot: those that ended, or all
            stepped: Any  # the VecEnv's array observations
            if self._step_subset:
                stepped, rewards, dones, infos = self._step_live(obs, clipped, active)
            else:
                stepped, rewards, dones, infos = self.env.step(clipped)
            new_obs = np.asarray(stepped, dtype=np.float32).reshape(n_envs, -1)
            live = np.flatnonzero(active)
            for i in live.tolist():
                trace[i].append((obs[i].copy(), actions[i].copy(), float(rewards[i])))
            ended = False
            for i in np.flatnonzero(dones & active).tolist():
                rows = self._episode_rows(trace[i], infos[i])
                trace[i] = []
                out.rows[i].append(rows)
                out.returns.append(float(rows["rewards"].sum()))
                out.successes.append(float(infos[i]["is_success"]) if "is_success" in infos[i] else np.nan)
                steps[i] += len(rows["rewards"])
                if on_episode is not None:
                    on_episode(i, rows)
                episode[i] += 1
                if steps[i] >= n_steps:
                    active[i] = False
                else:
                    z[i] = next_z(i, int(episode[i]))
                    ended = True
            if on_step is not None and on_step(len(live), locals()) is False:
                return None
            if max(len(trace[i]) for i in live.tolist()) >= self.max_episode_steps:
                raise ValueError(
                    f"the env never ended an episode within {self.max_episode_steps} steps; give it a time "
                    "limit (gymnasium's TimeLimit / max_episode_steps) so that every episode ends"
                )
            if ended:
                act = self.actor(z, np.arange(n_envs))
            obs = new_obs
        return out

    def _episode_rows(
        self, trace: list[tuple[np.ndarray, np.ndarray, float]], info: dict[str, Any]
    ) -> dict[str, np.ndarray]:
        """One ended episode's replay rows from its (obs, action, reward) steps and its final info."""
        obs = np.stack([t[0] for t in trace])
        final = np.reshape(info.get("terminal_observation", obs[-1]), -1).astype(np.float32)
        truncated = bool(info.get("TimeLimit.truncated", False))
        dones = np.zeros(len(trace), dtype=np.float32)
        dones[-1] = 0.0 if truncated else 1.0
        actions = np.stack([t[1] for t in trace])
        return {
            "observations": obs,
            "actions": np.clip(2.0 * (actions - self._low) / (self._high - self._low) - 1.0, -1.0, 1.0),
            "rewards": np.array([t[2] for t in trace], dtype=np.float32),
            "next_observations": np.concatenate([obs[1:], final[None]], axis=0),
            "dones": dones,
        }

    def transitions(self, episodes: Episodes, m: int, b: int) -> dict[str, np.ndarray]:
        """Episode b of task m as replay rows: actions scaled to [-1, 1] (SAC's convention), s' of the last
        step its final observation, done where the episode terminated (not where a time limit cut it)."""
        n = int(episodes.lengths[m, b])
        obs = episodes.obs[m, :n, b]
        assert episodes.final_obs is not None and episodes.truncated is not None
        next_obs = np.concatenate([episodes.obs[m, 1:n, b], episodes.final_obs[m, b][None]], axis=0)
        actions = 2.0 * (episodes.actions[m, :n, b] - self._low) / (self._high - self._low) - 1.0
        dones = np.zeros(n, dtype=np.float32)
        dones[-1] = 0.0 if episodes.truncated[m, b] else 1.0
        return {
            "observations": obs,
            "actions": np.clip(actions, -1.0, 1.0),
            "rewards": episodes.rewards[m, :n, b],
            "next_observations": next_obs,
            "dones": dones,
        }


@dataclass
class Streamed:
    """What ``LatentSampler.stream`` collected: per task, its episodes' replay rows, returns and success
    flags (NaN where the env's info has none), in the order they ended."""

    rows: list[list[dict[str, np.ndarray]]]
    returns: list[float] = field(default_factory=list)
    successes: list[float] = field(default_factory=list)


def _as_context(rows: dict[str, np.ndarray], policy: PEARLPolicy) -> th.Tensor:
    batch = TaskSamples(*(th.as_tensor(np.asarray(rows[f], np.float32).reshape(len(rows["rewards"]), -1),
                                       device=policy.device) for f in TaskSamples._fields))  # fmt: skip
    return context_rows(batch, policy.use_next_obs_in_context, policy.context_obs)


def posterior_path(
    sampler: LatentSampler,
    tasks: Sequence[Any],
    max_episodes: int,
    n_scored: int,
    sample_last: bool = True,
) -> Iterator[tuple[int, th.Tensor, th.Tensor, Episodes | None]]:
    """Yield (k, μ_k, σ²_k [M, d], episodes) for k = 0..max_episodes: stage k's ``n_scored`` episodes per
    task act on one z ~ q(z | the task's first k context episodes) (the prior N(0, I) for k = 0); the
    first of them is the task's context episode k + 1. Without ``sample_last`` the last stage samples
    nothing (its episodes are None)."""
    policy = sampler.policy
    d, n_tasks = policy.latent_dim, len(tasks)
    mu, var = th.zeros(n_tasks, d), th.ones(n_tasks, d)
    context: list[list[th.Tensor]] = [[] for _ in range(n_tasks)]
    for k in range(max_episodes + 1):
        if k == max_episodes and not sample_last:
            yield k, mu.clone(), var.clone(), None
            return
        z = mu + var.sqrt() * th.randn(n_tasks, d)
        episodes = sampler.sample(list(tasks), z, n_scored)
        assert episodes is not None  # no step hook: nothing stops it
        yield k, mu.clone(), var.clone(), episodes  # copies: the next stage updates mu and var in place
        if k == max_episodes:
            return
        with th.no_grad():
            for m in range(n_tasks):
                rows = sampler.transitions(episodes, m, 0)
                context[m].append(_as_context(rows, policy))
                mu_m, var_m = policy.encoder.posterior(th.cat(context[m], dim=0))
                mu[m], var[m] = mu_m.cpu(), var_m.cpu()


class PosteriorPolicy(FixedPolicy):
    """PEARL's actor on an inferred posterior q(z | c) = N(μ, σ²), with SB3's ``predict``: the posterior's
    mean and the actor's mean action with ``deterministic=True``; otherwise sampled actions on one z
    drawn when the policy is made (``resample_z`` draws another: z is fixed within an episode).

    :param policy: the trained PEARL policy
    :param mu: the posterior's mean [d]
    :param var: its variance [d]
    """

    def __init__(self, policy: PEARLPolicy, mu: th.Tensor, var: th.Tensor) -> None:
        self.policy = policy
        self.mu, self.var = mu.detach().clone(), var.detach().clone()
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space  # type: ignore[assignment]
        self.device = policy.device
        self.resample_z()

    def resample_z(self) -> None:
        """Draw the z that sampled actions act on, from the posterior (torch's global generator)."""
        self.z = self.mu + self.var.sqrt() * th.randn_like(self.mu)

    def _act(self, obs: th.Tensor, deterministic: bool) -> np.ndarray:
        z = (self.mu if deterministic else self.z).to(self.device)
        scaled = self.policy.actor(PEARLPolicy.condition(obs, z), deterministic).cpu().numpy()
        return self.policy.unscale_action(scaled)
