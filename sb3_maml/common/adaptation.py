"""Test-time adaptation: the training's inner loop (``MAML.inner_loop``) alone, and the adapted policy it
returns."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.common.batch import Batch
from sb3_maml.common.inner_loop import InnerLoop
from sb3_maml.common.policies import MAMLPolicy
from sb3_maml.common.sampler import Episodes, TaskSampler


class MetaLearner(Protocol):
    """What adapting and evaluating need of a meta-learner (``MAML`` is one): its policy, its inner loop,
    its episode processing and its evaluation env. Typed by this protocol rather than by the class, so
    that this module does not import the algorithm that imports it."""

    policy: MAMLPolicy
    fast_batch_size: int

    def inner_loop(self, fast_lr: float | None = None) -> InnerLoop: ...

    def process_episodes(self, episodes: Episodes, valid: bool = False) -> Batch: ...

    def evaluation_env(self, env: GymEnv | None = None) -> VecEnv: ...

    def using_torch_threads(self) -> contextlib.AbstractContextManager[None]: ...


class FixedPolicy:
    """SB3's ``predict`` for a policy fixed by adaptation (no memory): one observation or a batch in, actions
    in the action space out, ``state`` returned unchanged. A subclass says how a batch acts (``_act``)."""

    observation_space: spaces.Space
    action_space: spaces.Box
    device: th.device

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for one observation or a batch; ``state`` is returned unchanged."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.shape == self.observation_space.shape
        obs_t = th.as_tensor(obs.reshape(1 if single else len(obs), -1), device=self.device)
        with th.no_grad():
            actions = self._act(obs_t, deterministic)
        return (actions[0] if single else actions), state

    def _act(self, obs: th.Tensor, deterministic: bool) -> np.ndarray:
        raise NotImplementedError


class AdaptedPolicy(FixedPolicy):
    """The meta-policy's network under adapted parameters, with SB3's ``predict`` signature; actions are
    clipped to the action space.

    :param policy: the meta-policy (only its architecture is used: later training does not change this)
    :param params: the adapted flat actor parameters [P]
    """

    def __init__(self, policy: MAMLPolicy, params: th.Tensor) -> None:
        self.policy = policy
        self.params = params.detach().clone()
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space  # type: ignore[assignment]
        self.device = policy.device

    def _act(self, obs: th.Tensor, deterministic: bool) -> np.ndarray:
        mean, log_std = self.policy.mean_log_std(self.params, obs.to(self.params.dtype))
        actions = mean if deterministic else mean + th.exp(log_std) * th.randn_like(mean)
        return np.clip(actions.cpu().numpy(), self.action_space.low, self.action_space.high)


def adaptation_path(
    model: MetaLearner,
    env: VecEnv,
    tasks: Sequence[Any],
    num_steps: int,
    n_episodes: int | None = None,
    fast_lr: float | None = None,
    sample_last: bool = True,
) -> Iterator[tuple[int, th.Tensor, Episodes | None]]:
    """Yield (k, theta^k [M, P], episodes sampled with theta^k) for k = 0..num_steps, each step
    adapting on the episodes of the previous one. No timesteps are counted; the model is not changed.
    ``sample_last=False`` skips sampling with the final parameters (its episodes are then None)."""
    if not isinstance(num_steps, (int, np.integer)) or num_steps < 0:
        raise ValueError(f"num_steps must be an integer >= 0, got {num_steps!r}")
    n_episodes = model.fast_batch_size if n_episodes is None else n_episodes
    inner_loop = model.inner_loop(fast_lr)
    sampler = TaskSampler(env, model.policy)
    params = model.policy.get_flat_actor_params().expand(len(tasks), -1)
    for k in range(num_steps + 1):
        episodes = sampler.sample(tasks, params, n_episodes) if (k < num_steps or sample_last) else None
        yield k, params, episodes
        if k < num_steps:
            assert episodes is not None  # sampled (k < num_steps), and no on_step stops the sampler
            batch = model.process_episodes(episodes)
            params = inner_loop.step(params, batch).adapted
