"""One interface for every derivative MAML-TRPO takes, with two implementations chosen once per policy.

``Derivatives`` gives, for per-task parameters [M, P] on a packed ``Batch``:

- ``gradient(params, batch, loss, keep)``: the per-task gradient of a ``StepLoss``, the log-probabilities
  and action means of the pass and, with ``keep``, the loss's Hessian-vector product there (what the
  meta-gradient's Jacobian and the KL's Hessian through the adaptation are made of);
- ``fisher(params, obs, weight, dtype)``: v -> F v, the Hessian of the weighted KL at ``params``;
- ``mean(params, obs)``: the action means, by the same forward as ``gradient``'s.

``MLPDerivatives`` (``sb3_maml.curvature``) computes them in closed form for MLPs of Linear and ReLU /
Tanh / Identity layers (the paper's policy), on layer outputs alone, and can run its products in a lower
precision; ``AutogradDerivatives`` does the same by autograd on kept graphs for any policy.
``sb3_maml.derivative_engines.derivatives_for`` picks the closed form where the policy allows it. The
tests check the two against each other and against finite differences.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import torch as th

from sb3_maml.objectives import StepLoss
from sb3_maml.policies import MAMLPolicy, gaussian_log_prob
from sb3_maml.returns import Batch


class Curvature(Protocol):
    """v [M, P] -> H v of one loss at the parameters of its gradient pass."""

    def __call__(self, vectors: th.Tensor) -> th.Tensor: ...

    def to(self, dtype: th.dtype | None) -> Curvature: ...


@dataclass
class Gradient:
    """What one gradient pass gives: ``grad`` [M, P], ``log_prob`` [M, N], ``mean`` [M, N, A] and,
    when kept, the loss's Hessian-vector product ``curvature``."""

    grad: th.Tensor
    log_prob: th.Tensor
    mean: th.Tensor
    curvature: Curvature | None = None


class Derivatives(Protocol):
    """The derivative engine (see module docstring)."""

    closed_form: bool
    log_std_slice: slice  # where the log-stds sit in the flat parameters

    def gradient(self, params: th.Tensor, batch: Batch, loss: StepLoss, keep: bool = False) -> Gradient: ...

    def fisher(
        self, params: th.Tensor, obs: th.Tensor, weight: th.Tensor, dtype: th.dtype | None = None
    ) -> Callable[[th.Tensor], th.Tensor]: ...

    def mean(self, params: th.Tensor, obs: th.Tensor) -> th.Tensor: ...


@dataclass
class _AutogradHessian:
    """v -> H v by double backprop through a gradient kept with its graph."""

    grad: th.Tensor
    leaf: th.Tensor

    def __call__(self, vectors: th.Tensor) -> th.Tensor:
        return th.autograd.grad(self.grad, self.leaf, grad_outputs=vectors, retain_graph=True)[0]

    def to(self, dtype: th.dtype | None) -> _AutogradHessian:
        if dtype is not None and dtype != self.leaf.dtype:
            raise ValueError("a curvature dtype needs the closed-form derivatives")
        return self


class AutogradDerivatives:
    """``Derivatives`` by autograd, for any ``MAMLPolicy`` (``mean_log_std`` under ``vmap``)."""

    closed_form = False

    def __init__(self, policy: MAMLPolicy) -> None:
        self.policy = policy
        self.log_std_slice = policy.log_std_slice

    def gradient(self, params: th.Tensor, batch: Batch, loss: StepLoss, keep: bool = False) -> Gradient:
        with th.enable_grad():
            leaf = params.detach().requires_grad_()
            mean, log_std = self.policy.mean_log_std(leaf, batch.obs)
            log_prob = gaussian_log_prob(mean, log_std, batch.actions)
            (grad,) = th.autograd.grad(loss.per_step(log_prob).sum(), leaf, create_graph=keep)
        curvature = _AutogradHessian(grad, leaf) if keep else None
        return Gradient(grad.detach(), log_prob.detach(), mean.detach(), curvature)

    def fisher(
        self, params: th.Tensor, obs: th.Tensor, weight: th.Tensor, dtype: th.dtype | None = None
    ) -> Callable[[th.Tensor], th.Tensor]:
        if dtype is not None and dtype != params.dtype:
            raise ValueError("a curvature dtype needs the closed-form derivatives")
        return _AutogradFisher(self.policy, params, obs, weight)

    @th.no_grad()
    def mean(self, params: th.Tensor, obs: th.Tensor) -> th.Tensor:
        return self.policy.mean_log_std(params, obs)[0]


class _AutogradFisher:
    """Per-task Hessian of the KL at ``params`` by autograd.

    For KL(N(mu_old, s_old) || N(mu(theta'), s)) at mu = mu_old, s = s_old it is exactly
    E_s[J_mu^T diag(s^-2) J_mu] on the network's parameters, and 2 I on the log-stds (no cross
    terms), per unit of step weight: one forward-mode product J_mu u and one backward J_mu^T y on kept
    graphs.
    """

    def __init__(self, policy: MAMLPolicy, params: th.Tensor, obs: th.Tensor, weight: th.Tensor) -> None:
        self.log_std = policy.log_std_slice
        with th.enable_grad():
            self.leaf = params.detach().requires_grad_()
            self.mean, log_std = policy.mean_log_std(self.leaf, obs)
            # J_mu^T w as a differentiable function of a dummy w: its backward gives J_mu u (the
            # "double-vjp" forward-mode product), reusing this graph (twice as fast as torch.func.jvp).
            self.dummy = th.zeros_like(self.mean, requires_grad=True)
            (self.vjp,) = th.autograd.grad(self.mean, self.leaf, grad_outputs=self.dummy, create_graph=True)
        self.weight = weight.unsqueeze(-1) * th.exp(-2 * log_std.detach()).unsqueeze(-2)
        self.weight_sum = weight.sum(1, keepdim=True)  # 1 per task (0 for a task without steps)

    def __call__(self, vectors: th.Tensor) -> th.Tensor:
        (jmu,) = th.autograd.grad(self.vjp, self.dummy, grad_outputs=vectors, retain_graph=True)
        (fv,) = th.autograd.grad(self.mean, self.leaf, grad_outputs=jmu * self.weight, retain_graph=True)
        fv[:, self.log_std] += 2.0 * self.weight_sum * vectors[:, self.log_std]
        return fv
