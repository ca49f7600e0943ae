"""The actor of a ``MAMLPolicy`` as a plan of steps: its Linear layers (by their place in the flat
parameter layout) and elementwise activations, read from the policy's public modules.

One plan serves the batched forward under per-task parameters (``batched_mean``: all tasks of a
meta-batch in one batched matrix product per layer, the sampler's hot path) and the closed-form
derivatives (``sb3_maml.common.derivatives.closed_form``). An actor with any other module (a custom features
extractor, a normalization layer) has no plan, and both fall back to ``vmap`` / autograd.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_maml.common.context import CONTEXT, ContextFeatures

# Stateless elementwise activations, applied to a [tasks, rows, units] tensor as they are.
ELEMENTWISE = (
    nn.ReLU,
    nn.Tanh,
    nn.ELU,
    nn.LeakyReLU,
    nn.Sigmoid,
    nn.GELU,
    nn.SiLU,
    nn.Softplus,
    nn.Identity,
)


@dataclass(frozen=True)
class LinearStep:
    """x -> x W^T + b, with W and b the ``weight``-th and ``bias``-th actor parameters."""

    weight: int
    bias: int


@dataclass(frozen=True)
class ContextStep:
    """x -> [x, phi], with the context phi the ``context``-th actor parameter (CAVIA's input)."""

    context: int


PlanStep = LinearStep | ContextStep | nn.Module


def layer_plan(policy: ActorCriticPolicy, actor_names: Sequence[str]) -> list[PlanStep] | None:
    """The actor (policy MLP then action head) of an SB3 actor-critic policy as steps, its parameters
    found by name in ``actor_names`` (the flat layout's order), or None if some module is not a biased
    ``Linear`` or one of ``ELEMENTWISE``, or the features extractor is not a plain flatten."""
    extractor = policy.pi_features_extractor
    plan: list[PlanStep] = []
    if isinstance(extractor, ContextFeatures):
        plan.append(ContextStep(list(actor_names).index(CONTEXT)))
        extractor = extractor.features
    if type(extractor) is not FlattenExtractor:
        return None
    for prefix, net in (
        ("mlp_extractor.policy_net.", policy.mlp_extractor.policy_net),
        ("action_net.", policy.action_net),
    ):
        children = net.named_children() if isinstance(net, nn.Sequential) else [("", net)]
        for name, module in children:
            if type(module) is nn.Linear and module.bias is not None:
                base = f"{prefix}{name}." if name else prefix
                index = list(actor_names).index
                plan.append(LinearStep(index(base + "weight"), index(base + "bias")))
            elif type(module) in ELEMENTWISE:
                plan.append(module)
            else:
                return None
    return plan


def batched_mean(
    plan: Sequence[PlanStep], shapes: Sequence[th.Size], flat: th.Tensor, obs_dims: int
) -> Callable[[th.Tensor], th.Tensor]:
    """obs [M, N, ...] (or [M, ...], one per task) -> the actor's output under per-task parameters
    ``flat`` [M, P] (``shapes``: the actor parameters' shapes), with the weights sliced and transposed
    once for repeated calls."""
    n_tasks = flat.shape[0]
    parts = flat.split([s.numel() for s in shapes], dim=1)
    layers: list[tuple[th.Tensor, th.Tensor] | th.Tensor | nn.Module] = []
    for step in plan:
        if isinstance(step, LinearStep):
            weight = parts[step.weight].view(n_tasks, *shapes[step.weight])  # [M, out, in]
            layers.append((parts[step.bias].unsqueeze(1), weight.transpose(1, 2)))
        elif isinstance(step, ContextStep):
            layers.append(parts[step.context].unsqueeze(1))  # [M, 1, C]
        else:
            layers.append(step)

    def mean(obs: th.Tensor) -> th.Tensor:
        single = obs.dim() - 1 == obs_dims  # one observation per task
        x = obs.reshape(n_tasks, 1 if single else obs.shape[1], -1).to(flat.dtype)
        for layer in layers:
            if isinstance(layer, tuple):
                x = th.baddbmm(layer[0], x, layer[1])
            elif isinstance(layer, th.Tensor):
                x = th.cat([x, layer.expand(-1, x.shape[1], -1)], dim=-1)
            else:
                x = layer(x)
        return x.squeeze(1) if single else x

    return mean
