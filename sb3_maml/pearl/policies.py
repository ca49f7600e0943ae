"""PEARL's policy: SB3's SAC actor and twin critics conditioned on the task variable z (each reads the
observation with z appended), and the context encoder that infers z."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import SACPolicy

from sb3_maml.pearl.decoder import RewardDecoder
from sb3_maml.pearl.encoder import ContextEncoder


def check_context_obs(context_obs: Any, obs_dim: int) -> list[int]:
    """``context_obs`` as a list of distinct observation indices in [0, obs_dim), else a ValueError."""
    indices = list(context_obs) if isinstance(context_obs, (list, tuple, range, np.ndarray)) else None
    if (
        not indices
        or not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in indices)
        or len(set(indices)) != len(indices)
        or not all(0 <= i < obs_dim for i in indices)
    ):
        raise ValueError(
            f"context_obs must be a non-empty list of distinct observation indices in [0, {obs_dim}), "
            f"got {context_obs!r}"
        )
    return [int(i) for i in indices]


class PEARLPolicy(SACPolicy):
    """SAC's policy on the observation joined with z, plus ``encoder`` (with its own Adam).

    ``predict`` acts on ``task_z``, the prior's mean (0); an adapted policy (``PEARL.adapt``) carries the
    inferred z.

    :param latent_dim: the size of z (PEARL's default: 5)
    :param encoder_arch: the encoder's hidden layers (PEARL's: [200, 200, 200])
    :param use_next_obs_in_context: whether a transition's context vector includes s' (the paper's
        c = (s, a, r, s'))
    :param context_obs: the observation entries (indices) that s and s' carry into a context vector;
        None: all of them (the paper's)
    :param context_lr: the encoder's Adam step size (PEARL's: 3e-4)
    :param reward_decoder: build the module ``reward_decoder`` (PEARL sets it: ``reward_decoder_coef > 0``),
        trained with the encoder by the encoder's Adam; else ``reward_decoder`` is None
    :param decoder_arch: the reward decoder's hidden layers (default: ``encoder_arch``)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        latent_dim: int = 5,
        encoder_arch: list[int] | None = None,
        use_next_obs_in_context: bool = True,
        context_obs: list[int] | None = None,
        context_lr: float = 3e-4,
        reward_decoder: bool = False,
        decoder_arch: list[int] | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise TypeError(f"PEARL needs a flat Box observation space, got {observation_space}")
        self.latent_dim = int(latent_dim)
        self.encoder_arch = [200, 200, 200] if encoder_arch is None else list(encoder_arch)
        self.use_next_obs_in_context = bool(use_next_obs_in_context)
        obs_dim = int(observation_space.shape[0])
        self.context_obs = None if context_obs is None else check_context_obs(context_obs, obs_dim)
        self.context_lr = float(context_lr)
        if decoder_arch is not None and not reward_decoder:
            raise ValueError("decoder_arch applies with a reward decoder only (reward_decoder_coef > 0)")
        self.reward_decoder_enabled = bool(reward_decoder)
        self.decoder_arch = list(self.encoder_arch if decoder_arch is None else decoder_arch)
        self.conditioned_space = spaces.Box(-np.inf, np.inf, (obs_dim + self.latent_dim,), np.float32)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.encoder = ContextEncoder(self.context_dim, self.latent_dim, self.encoder_arch).to(self.device)
        self.reward_decoder: RewardDecoder | None = None
        params = list(self.encoder.parameters())
        if self.reward_decoder_enabled:
            obs_dim = int(self.observation_space.shape[0])  # type: ignore[index]
            act_dim = int(np.prod(self.action_space.shape))  # type: ignore[arg-type]
            self.reward_decoder = RewardDecoder(obs_dim, act_dim, self.latent_dim, self.decoder_arch)
            self.reward_decoder.to(self.device)
            params += list(self.reward_decoder.parameters())
        self.encoder_optimizer = self.optimizer_class(  # type: ignore[call-arg]
            params, lr=self.context_lr, **self.optimizer_kwargs
        )
        self.task_z = th.zeros(self.latent_dim)  # not a weight: no state_dict entry

    @property
    def context_dim(self) -> int:
        """The size of one transition's context vector: s, a, r (and s'), s and s' cut to ``context_obs``."""
        obs_dim = int(self.observation_space.shape[0])  # type: ignore[index]
        obs_dim = obs_dim if self.context_obs is None else len(self.context_obs)
        act_dim = int(np.prod(self.action_space.shape))  # type: ignore[arg-type]
        return obs_dim * (2 if self.use_next_obs_in_context else 1) + act_dim + 1

    def make_features_extractor(self) -> BaseFeaturesExtractor:
        """The actor's and critics' extractor flattens the observation joined with z."""
        return FlattenExtractor(self.conditioned_space)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Any:
        return super().make_actor(features_extractor or self.make_features_extractor())

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> Any:
        return super().make_critic(features_extractor or self.make_features_extractor())

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            latent_dim=self.latent_dim,
            encoder_arch=self.encoder_arch,
            use_next_obs_in_context=self.use_next_obs_in_context,
            context_obs=self.context_obs,
            context_lr=self.context_lr,
            reward_decoder=self.reward_decoder_enabled,
            decoder_arch=self.decoder_arch if self.reward_decoder_enabled else None,
        )
        return data

    @staticmethod
    def condition(obs: th.Tensor, z: th.Tensor) -> th.Tensor:
        """obs [..., D] joined with z ([d], or one row per observation [..., d])."""
        return th.cat([obs, z.to(obs.dtype).expand(*obs.shape[:-1], z.shape[-1])], dim=-1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        obs = th.as_tensor(observation).float().flatten(1)  # a flat Box (checked in __init__)
        return self.actor(self.condition(obs, self.task_z.to(obs.device)), deterministic)
