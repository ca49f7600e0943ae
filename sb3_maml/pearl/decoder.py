"""A reward decoder for PEARL's encoder (an option beyond the paper, in the manner of VariBAD, Zintgraf et al.
2020): an MLP predicts a transition's reward from (s, a, s') and the task variable z, and its squared error,
back-propagated through z, trains the encoder to hold what the rewards depend on but the observation does
not show. PEARL's own encoder objective (the critics' error) reaches z only through the value of the whole
future, a weak and noisy signal where each reward fixes the task only to a curve (a hidden goal)."""

from __future__ import annotations

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


class RewardDecoder(nn.Module):
    """r̂(s, a, s', z): an MLP over the full observations (so that z need not carry what they show).

    :param obs_dim: the observation's size
    :param act_dim: the action's size
    :param latent_dim: the size of z
    :param net_arch: hidden layer sizes
    """

    def __init__(self, obs_dim: int, act_dim: int, latent_dim: int, net_arch: list[int]) -> None:
        super().__init__()
        self.net = nn.Sequential(*create_mlp(2 * obs_dim + act_dim + latent_dim, 1, net_arch))

    def forward(self, obs: th.Tensor, actions: th.Tensor, next_obs: th.Tensor, z: th.Tensor) -> th.Tensor:
        """The predicted reward [..., 1] of rows [..., ·] (z one row per transition)."""
        return self.net(th.cat([obs, actions, next_obs, z], dim=-1))
