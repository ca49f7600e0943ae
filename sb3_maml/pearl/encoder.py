"""PEARL's probabilistic context encoder (Rakelly et al. 2019, Sec. 4.1): each transition (s, a, r, s') gives
a Gaussian factor Ψ(z | c_n) = N(μ_n, σ²_n), and the posterior over the task variable is their normalised
product, q(z | c_1..N) ∝ Π_n Ψ(z | c_n) — a function of the set of transitions, not of their order."""

from __future__ import annotations

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

MIN_VARIANCE = 1e-7  # the reference code's floor under softplus, so that 1 / σ² stays finite


def product_of_gaussians(mu: th.Tensor, var: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """The normalised product of N Gaussian factors [..., N, d] (diagonal): precision-weighted mean and
    the variance 1 / Σ 1/σ²_n, each [..., d]."""
    precision = 1.0 / var.clamp(min=MIN_VARIANCE)
    var_post = 1.0 / precision.sum(dim=-2)
    mu_post = var_post * (mu * precision).sum(dim=-2)
    return mu_post, var_post


def kl_to_unit_prior(mu: th.Tensor, var: th.Tensor) -> th.Tensor:
    """KL(N(μ, diag σ²) || N(0, I)) summed over the latent's dimensions: [..., d] -> [...]."""
    return 0.5 * (var + mu.square() - 1.0 - th.log(var)).sum(dim=-1)


class ContextEncoder(nn.Module):
    """An MLP from one transition to its factor's (μ, σ²), σ² = softplus(·); ``posterior`` multiplies a
    task's factors.

    :param context_dim: the size of one transition's vector (obs, action, reward[, next obs])
    :param latent_dim: the size of z
    :param net_arch: hidden layer sizes (PEARL's: three of 200)
    """

    def __init__(self, context_dim: int, latent_dim: int, net_arch: list[int]) -> None:
        super().__init__()
        self.net = nn.Sequential(*create_mlp(context_dim, 2 * latent_dim, net_arch))
        self.latent_dim = latent_dim

    def factors(self, context: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Per-transition factors of context [..., N, context_dim]: (μ_n, σ²_n), each [..., N, d]."""
        out = self.net(context)
        mu, raw = out[..., : self.latent_dim], out[..., self.latent_dim :]
        return mu, nn.functional.softplus(raw).clamp(min=MIN_VARIANCE)

    def posterior(self, context: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """q(z | context) for context [..., N, context_dim] with N >= 1: (μ, σ²), each [..., d]."""
        if context.shape[-2] == 0:
            raise ValueError("the posterior needs at least one transition; with none, z follows the prior")
        return product_of_gaussians(*self.factors(context))
