"""MAML's inner loop, the one adaptation code: training, the line search's re-adaptation, ``MAML.adapt``
and evaluation all step through ``InnerLoop.step``.

theta^{k+1} = theta^k - alpha grad L_in(theta^k; D^k) per task, with the inner loss of ``objectives.py``
on the batch D^k sampled with theta^k, differentiated by the model's one ``Derivatives`` engine. alpha is
a float, or a vector [P] of per-parameter step sizes (Meta-SGD, ``MAML(learn_fast_lr=True)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch as th

from sb3_maml.common.batch import Batch
from sb3_maml.common.derivatives.interface import Curvature, Derivatives
from sb3_maml.common.losses import StepLoss


@dataclass
class InnerStep:
    """One inner step of every task: the ``batch`` it was taken on, the parameters ``params`` [M, P] it
    started from (where the batch was sampled), the sampler's log-probabilities ``old_log_prob`` [M, N],
    the parameters ``adapted`` [M, P] it gave, the inner loss's ``gradient`` [M, P] at ``params`` and, if
    kept, its Hessian product there."""

    batch: Batch
    params: th.Tensor
    old_log_prob: th.Tensor
    adapted: th.Tensor
    gradient: th.Tensor
    curvature: Curvature | None = None


def adapted_entries(fast_lr: float | th.Tensor) -> th.Tensor | None:
    """Where per-parameter step sizes [P] are nonzero (bool [P]): the only entries an inner step's
    gradient and its Jacobian's H v are needed at; None where every entry adapts (a float step)."""
    if not isinstance(fast_lr, th.Tensor):
        return None
    adapted = fast_lr != 0
    return None if bool(adapted.all()) else adapted


class InnerLoop:
    """Policy-gradient inner steps of step size ``fast_lr`` (a float, or per-parameter [P]) on the inner
    loss ``inner_loss``."""

    def __init__(self, derivatives: Derivatives, fast_lr: float | th.Tensor, inner_loss: str) -> None:
        self.derivatives = derivatives
        self.fast_lr = fast_lr
        self.inner_loss = inner_loss
        self.adapted = adapted_entries(fast_lr)  # where the step's gradient is needed (None: everywhere)

    def jacobian_vp(self, curvature: Curvature, vectors: th.Tensor, transpose: bool) -> th.Tensor:
        """The Jacobian of one inner step, d theta^{k+1} / d theta^k = I - diag(alpha) H_k, times vectors
        [M, P] (or its transpose, I - H_k diag(alpha), since H_k is symmetric), with ``curvature`` the step's
        inner-loss Hessian product: how a derivative with respect to the adapted parameters reaches the
        ones before. Where alpha adapts a block (ANIL, CAVIA), H_k is applied only from it (transpose) or
        only into it."""
        alpha = self.fast_lr.to(vectors.dtype) if isinstance(self.fast_lr, th.Tensor) else self.fast_lr
        if transpose:
            return vectors - curvature(alpha * vectors)
        return vectors - alpha * curvature(vectors, self.adapted)

    def loss(self, batch: Batch, old_log_prob: th.Tensor | None = None) -> StepLoss:
        """The inner loss on ``batch``, summed over tasks (each task's gradient is its own)."""
        return StepLoss(self.inner_loss, batch.advantages, batch.mask, old_log_prob)

    def step(
        self,
        params: th.Tensor,
        batch: Batch,
        old_log_prob: th.Tensor | None = None,
        keep_curvature: bool = False,
    ) -> InnerStep:
        """One step from ``params`` ([P], shared, or [M, P]) on ``batch``; ``old_log_prob`` defaults to
        the log-probabilities at ``params``, where the batch was sampled."""
        params = params.detach()
        if params.dim() == 1:
            params = params.expand(batch.obs.shape[0], -1)
        loss = self.loss(batch, old_log_prob)
        pass_ = self.derivatives.gradient(params, batch, loss, keep=keep_curvature, outputs=self.adapted)
        old = pass_.log_prob if old_log_prob is None else old_log_prob
        grad = pass_.grad.detach()
        return InnerStep(batch, params, old, (params - self.fast_lr * grad).detach(), grad, pass_.curvature)

    def adapt(self, theta: th.Tensor, steps: Sequence[InnerStep]) -> th.Tensor:
        """The adapted parameters [M, P] from any ``theta`` [P], redoing ``steps`` on their batches (with
        their sampler's log-probabilities)."""
        params = theta
        for step in steps:
            params = self.step(params, step.batch, step.old_log_prob).adapted
        return params
