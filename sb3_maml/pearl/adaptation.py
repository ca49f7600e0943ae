"""PEARL's rollouts and test-time inference: a sampler whose actor reads z, the posterior path over
fresh context episodes (posterior sampling), and the adapted policy that acts on the inferred z."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.common.sampler import Episodes, TaskSampler
from sb3_maml.pearl.buffers import TaskSamples
from sb3_maml.pearl.policies import PEARLPolicy

if TYPE_CHECKING:
    from sb3_maml.pearl.pearl import PEARL


def context_rows(batch: TaskSamples, use_next_obs: bool) -> th.Tensor:
    """The encoder's input [T, N, context_dim]: (s, a, r[, s']) of each transition."""
    parts = [batch.observations, batch.actions, batch.rewards]
    if use_next_obs:
        parts.append(batch.next_observations)
    return th.cat(parts, dim=-1)


class LatentSampler(TaskSampler):
    """The task sampler with SAC's squashed Gaussian actor on (obs, z): ``params`` are the tasks' z
    [n_tasks, d]; actions are sampled (``deterministic=False``) or the mean's tanh. It keeps every
    episode's last observation, the s' of its last transition."""

    policy: PEARLPolicy  # type: ignore[assignment]

    def __init__(self, env: VecEnv, policy: PEARLPolicy, deterministic: bool = False) -> None:
        super().__init__(env, policy)  # type: ignore[arg-type]
        self.keep_terminal_obs = True
        self.deterministic = deterministic

    def actor(
        self, params: th.Tensor, slot_task: np.ndarray, generators: Sequence[th.Generator] | None = None
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        policy = self.policy
        if not th.isfinite(params).all():
            raise ValueError("the sampler was given a non-finite z (NaN/inf); nothing was stepped")
        z = params.detach().to(policy.device, th.float32)
        z = z[th.as_tensor(slot_task)] if z.dim() == 2 else z.expand(len(slot_task), -1)
        low = th.as_tensor(self._low, device=policy.device)
        span = th.as_tensor(self._high - self._low, device=policy.device)
        deterministic = self.deterministic

        @th.no_grad()
        def act(obs: np.ndarray, out: np.ndarray) -> np.ndarray:
            obs_t = th.as_tensor(obs, dtype=th.float32, device=policy.device)
            mean, log_std, _ = policy.actor.get_action_dist_params(th.cat([obs_t, z], dim=1))
            if not deterministic:
                if generators is None:
                    noise = th.randn_like(mean)
                else:  # slot i's own generator (idle slots past the list: the global one)
                    noise = th.stack([
                        th.randn(mean.shape[1:], generator=generators[i]) if i < len(generators)
                        else th.randn(mean.shape[1:]) for i in range(len(mean))
                    ])  # fmt: skip
                mean = mean + log_std.exp() * noise
            scaled = th.tanh(mean)  # SAC's squashed action in [-1, 1]
            out[...] = (low + 0.5 * (scaled + 1.0) * span).reshape(out.shape).cpu().numpy()
            return out

        return act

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


def _as_context(rows: dict[str, np.ndarray], use_next_obs: bool, device: th.device) -> th.Tensor:
    batch = TaskSamples(*(th.as_tensor(np.asarray(rows[f], np.float32).reshape(len(rows["rewards"]), -1),
                                       device=device) for f in TaskSamples._fields))  # fmt: skip
    return context_rows(batch, use_next_obs)


def posterior_path(
    model: PEARL,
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
    policy = model.policy
    d, n_tasks = policy.latent_dim, len(tasks)
    mu, var = th.zeros(n_tasks, d), th.ones(n_tasks, d)
    context: list[list[th.Tensor]] = [[] for _ in range(n_tasks)]
    for k in range(max_episodes + 1):
        if k == max_episodes and not sample_last:
            yield k, mu, var, None
            return
        z = mu + var.sqrt() * th.randn(n_tasks, d)
        episodes = sampler.sample(list(tasks), z, n_scored)
        assert episodes is not None  # no step hook: nothing stops it
        yield k, mu, var, episodes
        if k == max_episodes:
            return
        with th.no_grad():
            for m in range(n_tasks):
                rows = sampler.transitions(episodes, m, 0)
                context[m].append(_as_context(rows, policy.use_next_obs_in_context, policy.device))
                mu_m, var_m = policy.encoder.posterior(th.cat(context[m], dim=0))
                mu[m], var[m] = mu_m.cpu(), var_m.cpu()


class PosteriorPolicy:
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
        self.action_space = policy.action_space
        self.resample_z()

    def resample_z(self) -> None:
        """Draw the z that sampled actions act on, from the posterior (torch's global generator)."""
        self.z = self.mu + self.var.sqrt() * th.randn_like(self.mu)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for one observation or a batch, in the action space; ``state`` is returned unchanged."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.shape == self.observation_space.shape
        obs_t = th.as_tensor(obs.reshape(1 if single else len(obs), -1), device=self.policy.device)
        z = (self.mu if deterministic else self.z).to(self.policy.device)
        with th.no_grad():
            scaled = self.policy.actor(PEARLPolicy.condition(obs_t, z), deterministic).cpu().numpy()
        actions = self.policy.unscale_action(scaled)
        return (actions[0] if single else actions), state
