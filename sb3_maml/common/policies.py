"""The meta-policy: an SB3 ``ActorCriticPolicy`` with the paper's defaults that can act under given
(adapted) parameters.

MAML needs the action distribution as a function of the parameters, theta -> pi_theta(a | s), so that
the inner step theta' = theta - alpha * grad L(theta) can be differentiated. ``MAMLPolicy`` keeps its
actor parameters (policy MLP, action head, state-independent log-std) as one flat vector layout and
evaluates the Gaussian's mean under any flat vector with ``torch.func.functional_call``; a leading
task dimension is handled by ``torch.func.vmap``, so all tasks of a meta-batch run in one call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn
from torch.func import functional_call, vmap

from sb3_maml.common.context import CONTEXT, ContextFeatures
from sb3_maml.common.mlp_plan import batched_mean, layer_plan

# The modules (and log_std, and CAVIA's context) that define the action distribution; the value net is not
# adapted.
_ACTOR_MODULES = ("mlp_extractor.policy_net.", "action_net.", "log_std", CONTEXT)
# ANIL's head: the last linear layer of the mean and the log-stds (the output distribution's own parameters).
HEAD = ("action_net.", "log_std")


class NoOptimizer:
    """Stands in for SB3's optimizer: MAML moves theta with its own TRPO step, so an optimizer is never
    stepped, and constructing any ``torch.optim.Optimizer`` imports ``torch._dynamo`` (+70 MB of
    resident memory, measured). Keeps SB3's ``param_groups`` so that SB3 code reading the learning rate
    still works."""

    def __init__(self, params: Any, lr: float, **kwargs: Any) -> None:
        self.param_groups = [{"params": list(params), "lr": lr, **kwargs}]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None


class MAMLPolicy(ActorCriticPolicy):
    """Gaussian MLP policy of the CARML paper: 2x100 ReLU, tanh on the action mean, state-independent
    log-std (the value head is unused: MAML fits a linear baseline per task).

    :param observation_space: observation space
    :param action_space: a ``Box`` action space
    :param lr_schedule: learning-rate schedule (SB3 builds an optimizer with it; MAML does not use it)
    :param net_arch: SB3 ``net_arch``; default ``dict(pi=[100, 100], vf=[])``
    :param activation_fn: hidden activation; default ``nn.ReLU``
    :param log_std_init: initial log standard deviation (0: std 1, as in pytorch-maml-rl)
    :param context_size: CAVIA's context vector, appended to the features (``ContextFeatures``); 0: none.
        Set by ``MetaAlgorithm(adapted_params="context", context_size=...)``; needs
        ``share_features_extractor``
    :param optimizer_class: never stepped by MAML; default ``NoOptimizer``
    :param kwargs: passed to ``ActorCriticPolicy``
    """

    action_space: spaces.Box  # checked in __init__
    log_fast_lr: nn.Parameter  # Meta-SGD's log step sizes [P]: only set by MAML(learn_fast_lr=True)

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        log_std_init: float = 0.0,
        context_size: int = 0,
        optimizer_class: type = NoOptimizer,
        **kwargs: Any,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"MAMLPolicy needs a Box action space, got {action_space}")
        if context_size and not kwargs.get("share_features_extractor", True):
            raise ValueError("a context (context_size > 0) needs share_features_extractor=True")
        self.context_size = int(context_size)
        if net_arch is None:
            net_arch = dict(pi=[100, 100], vf=[])
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            log_std_init=log_std_init,
            optimizer_class=optimizer_class,
            **kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        if self.context_size:  # the context joins the features that both MLPs read
            self.features_extractor = ContextFeatures(self.features_extractor, self.context_size)
            self.pi_features_extractor = self.vf_features_extractor = self.features_extractor
            self.features_dim = self.features_extractor.features_dim
        super()._build(lr_schedule)
        # tanh on the action mean (the paper's output layer); the Linear keeps its parameters.
        self.action_net = nn.Sequential(self.action_net, nn.Tanh())
        named = dict(self.named_parameters())
        self.actor_names = [n for n in named if n.startswith(_ACTOR_MODULES)]
        self.actor_shapes = [named[n].shape for n in self.actor_names]
        self.actor_sizes = [named[n].numel() for n in self.actor_names]
        # The actor as Linear / activation steps (None: not a plain MLP): tasks then run as batched matmuls.
        self.layer_plan = layer_plan(self, self.actor_names)

    # --- flat actor parameters -------------------------------------------------------------------
    @property
    def log_std_slice(self) -> slice:
        """Where the log-stds sit in the flat actor parameters."""
        index = self.actor_names.index("log_std")
        start = sum(self.actor_sizes[:index])
        return slice(start, start + self.actor_sizes[index])

    def actor_mask(self, prefixes: tuple[str, ...]) -> th.Tensor:
        """1 on the flat actor parameters whose names start with one of ``prefixes``, else 0 [P]."""
        parts = [
            th.full((size,), float(name.startswith(prefixes)))
            for name, size in zip(self.actor_names, self.actor_sizes, strict=True)
        ]
        return th.cat(parts).to(self.device)

    def get_flat_actor_params(self) -> th.Tensor:
        """A detached copy of the actor parameters as one vector (the theta of MAML)."""
        named = dict(self.named_parameters())
        return th.cat([named[n].detach().reshape(-1) for n in self.actor_names]).clone()

    @th.no_grad()
    def set_flat_actor_params(self, flat: th.Tensor) -> None:
        named = dict(self.named_parameters())
        for name, part in zip(self.actor_names, flat.split(self.actor_sizes), strict=True):
            named[name].copy_(part.view_as(named[name]))

    def unflatten(self, flat: th.Tensor) -> dict[str, th.Tensor]:
        """Views of a flat vector [P] as the named actor parameters."""
        parts = flat.split(self.actor_sizes)
        return {n: p.view(s) for n, p, s in zip(self.actor_names, parts, self.actor_shapes, strict=True)}

    # --- the action distribution under given parameters ------------------------------------------
    def _mean_log_std(self, flat: th.Tensor, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        params = self.unflatten(flat)
        if self.context_size:
            extractor = {"context": params[CONTEXT]}
            features = functional_call(self.pi_features_extractor, extractor, (obs,))
        else:
            features = self.pi_features_extractor(obs)
        pi_net = {k[len("mlp_extractor.policy_net.") :]: v for k, v in params.items() if k.startswith("mlp_")}
        head = {k[len("action_net.") :]: v for k, v in params.items() if k.startswith("action_net.")}
        latent = functional_call(self.mlp_extractor.policy_net, pi_net, (features,))
        return functional_call(self.action_net, head, (latent,)), params["log_std"]

    def _batched_mean_log_std(self, flat: th.Tensor, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``vmap(_mean_log_std)`` for plain MLPs, as batched matrix products: [M, P], [M, N, ...]."""
        log_std = flat[:, self.log_std_slice].view(
            flat.shape[0], *self.actor_shapes[self.actor_names.index("log_std")]
        )
        return self._batched_mean(flat)(obs), log_std

    def _batched_mean(self, flat: th.Tensor) -> Callable[[th.Tensor], th.Tensor]:
        """obs [M, N, ...] (or [M, ...], one per task) -> means under ``flat`` [M, P], prepared once: the
        sampler calls it at every vector step."""
        plan, obs_shape = self.layer_plan, self.observation_space.shape
        assert plan is not None and obs_shape is not None  # callers check the plan; SB3 spaces have shapes
        return batched_mean(plan, self.actor_shapes, flat, len(obs_shape))

    def mean_function(self, flat: th.Tensor) -> Callable[[th.Tensor], th.Tensor]:
        """obs -> ``mean_log_std(flat, obs)[0]``, prepared once for repeated calls under the same
        parameters."""
        if flat.dim() == 2 and self.layer_plan is not None:
            return self._batched_mean(flat)
        return lambda obs: self.mean_log_std(flat, obs)[0]

    def mean_log_std(self, flat: th.Tensor, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean [..., N, A] and log-std [..., A] under flat parameters [..., P] for observations
        [..., N, obs_dim]; a leading task dimension on both is mapped with ``vmap`` (or, for a plain
        MLP, evaluated with batched matrix products, the same function)."""
        if flat.dim() == 1:
            return self._mean_log_std(flat, obs)
        if flat.dim() == 2:
            if self.layer_plan is not None:
                return self._batched_mean_log_std(flat, obs)
            return vmap(self._mean_log_std)(flat, obs)
        raise ValueError(f"flat parameters must be [P] or [tasks, P], got shape {tuple(flat.shape)}")


def gaussian_log_prob(mean: th.Tensor, log_std: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """log N(actions; mean, diag(exp(log_std))^2), summed over the action dimension."""
    if log_std.dim() < mean.dim():
        log_std = log_std.unsqueeze(-2)
    z = (actions - mean) * th.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_kl(
    mean_old: th.Tensor, log_std_old: th.Tensor, mean_new: th.Tensor, log_std_new: th.Tensor
) -> th.Tensor:
    """KL(N_old || N_new) of diagonal Gaussians, summed over the action dimension."""
    if log_std_old.dim() < mean_old.dim():
        log_std_old = log_std_old.unsqueeze(-2)
    if log_std_new.dim() < mean_new.dim():
        log_std_new = log_std_new.unsqueeze(-2)
    var_ratio = th.exp(2 * (log_std_old - log_std_new))
    mean_term = (mean_old - mean_new).pow(2) * th.exp(-2 * log_std_new)
    return (log_std_new - log_std_old + 0.5 * (var_ratio + mean_term) - 0.5).sum(-1)
