"""``Derivatives`` (``interface``) by autograd on kept graphs, for any ``MAMLPolicy``: the reference the
closed form is checked against, and the engine for policies it cannot read."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch as th

from sb3_maml.common.batch import Batch
from sb3_maml.common.derivatives.interface import Gradient
from sb3_maml.common.losses import StepLoss
from sb3_maml.common.policies import MAMLPolicy, gaussian_log_prob


@dataclass
class _AutogradHessian:
    """v -> H v by double backprop through a gradient kept with its graph."""

    grad: th.Tensor
    leaf: th.Tensor

    def __call__(self, vectors: th.Tensor, outputs: th.Tensor | None = None) -> th.Tensor:
        product = th.autograd.grad(self.grad, self.leaf, grad_outputs=vectors, retain_graph=True)[0]
        return product if outputs is None else product * outputs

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

    def gradient(
        self,
        params: th.Tensor,
        batch: Batch,
        loss: StepLoss,
        keep: bool = False,
        outputs: th.Tensor | None = None,
    ) -> Gradient:
        with th.enable_grad():
            leaf = params.detach().requires_grad_()
            mean, log_std = self.policy.mean_log_std(leaf, batch.obs)
            log_prob = gaussian_log_prob(mean, log_std, batch.actions)
            (grad,) = th.autograd.grad(loss.per_step(log_prob).sum(), leaf, create_graph=keep)
        curvature = _AutogradHessian(grad, leaf) if keep else None
        grad = grad.detach() if outputs is None else grad.detach() * outputs  # the graph keeps every entry
        return Gradient(grad, log_prob.detach(), mean.detach(), curvature)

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
