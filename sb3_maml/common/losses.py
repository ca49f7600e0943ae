"""The per-task losses of MAML-TRPO, each defined once, as a function of log-probabilities on a packed
``Batch``.

Every loss has the form L_m = -(1/n_m) sum_t mask_t A_t f(log pi(a_t|s_t)), one value per task, [M]:
a mean over that task's valid steps of a per-step term. ``StepLoss`` holds that one definition; what
the closed-form derivatives need (the per-step l'_t and l''_t with respect to the log-probability) is
derived from it by autograd on the per-step term, so a new loss is one new ``f`` and is covered by the
same tests.

Inner losses (Rothfuss et al. 2019, "ProMP", section 4):

- ``"reinforce"``: f = log pi_theta(a|s), the log-likelihood form used by Finn et al. 2017 and
  pytorch-maml-rl. Its gradient is the policy gradient, but its Hessian, E[grad^2 log pi A], misses
  the term E[grad log pi grad log pi^T A] that comes from the samples depending on theta, so the
  meta-gradient through the inner step is biased.
- ``"lvc"`` (low variance curvature): f = pi_theta(a|s) / pi_theta_old(a|s), with pi_theta_old the
  policy that sampled the batch (ProMP writes it as a stop-gradient of pi_theta at theta_old). At
  theta_old the ratio is exactly 1, so value and gradient equal REINFORCE's; its Hessian
  E[(grad^2 log pi + grad log pi grad log pi^T) A] keeps the missing term per step (dropping only the
  cross-time terms, which is what makes its variance low). Using the stored old log-probabilities
  rather than a literal stop-gradient makes the loss an ordinary function of theta (an importance-
  sampled estimate away from theta_old), so its derivatives can be checked by finite differences.

The outer loss is TRPO's importance-sampled surrogate, -E[pi_new / pi_old A]: the ``"lvc"`` form on the
validation batch. ProMP's outer loss is PPO's clipped surrogate, -E[min(r A, clip(r, 1 - eps, 1 + eps) A)]
with r = pi_new / pi_old (``StepLoss("clip", ..., clip_range=eps)``), which equals the ``"lvc"`` form where
r is inside the clip range or the clipping would raise the objective.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch as th

INNER_LOSSES = ("lvc", "reinforce")

# f(log_prob, old_log_prob) per step; the loss is -(1/n) sum_t mask_t A_t f.
_TERMS: dict[str, Callable[[th.Tensor, th.Tensor], th.Tensor]] = {
    "lvc": lambda lp, old: th.exp(lp - old),
    "reinforce": lambda lp, old: lp,
}


def masked_mean(x: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Mean over dim 1 of x [M, N] where mask is 1; [M]."""
    return (x * mask).sum(1) / mask.sum(1).clamp(min=1)


@dataclass
class StepLoss:
    """sum_m scale_m * L_m of a loss ``kind`` on advantages and a mask [M, N].

    ``old_log_prob`` [M, N] is the sampling policy's; None means the log-probabilities the loss is
    evaluated at are the sampling policy's own (the ratio is then exactly 1). ``scale``: one factor for
    every task, or one per task [M] (the meta-objective's task weights).
    """

    kind: str
    advantages: th.Tensor
    mask: th.Tensor
    old_log_prob: th.Tensor | None = None
    scale: float | th.Tensor = 1.0
    clip_range: float | None = None  # the "clip" kind's epsilon

    def __post_init__(self) -> None:
        if self.kind == "clip":
            if self.clip_range is None or not 0 < self.clip_range < 1:
                raise ValueError(f"the clipped surrogate needs clip_range in (0, 1), got {self.clip_range!r}")
        elif self.kind not in _TERMS:
            raise ValueError(f"inner_loss must be one of {INNER_LOSSES}, got {self.kind!r}")

    def per_step(self, log_prob: th.Tensor, tasks: slice = slice(None)) -> th.Tensor:
        """The loss's per-step terms [m, N] for the tasks ``tasks`` (their sum is the loss)."""
        old = log_prob.detach() if self.old_log_prob is None else self.old_log_prob[tasks]
        mask = self.mask[tasks]
        scale = self.scale[tasks].unsqueeze(1) if isinstance(self.scale, th.Tensor) else self.scale
        if self.kind == "clip":
            assert self.clip_range is not None  # checked in __post_init__
            ratio, adv = th.exp(log_prob - old), self.advantages[tasks]
            clipped = ratio.clamp(1 - self.clip_range, 1 + self.clip_range)
            objective = th.minimum(ratio * adv, clipped * adv)
            return -scale * objective * mask / mask.sum(1, keepdim=True).clamp(min=1)
        weight = self.advantages[tasks] * mask / mask.sum(1, keepdim=True).clamp(min=1)
        return -scale * weight * _TERMS[self.kind](log_prob, old)

    def per_task(self, log_prob: th.Tensor) -> th.Tensor:
        """scale * L_m, [M]."""
        return self.per_step(log_prob).sum(1)

    def step_derivatives(self, log_prob: th.Tensor, tasks: slice) -> tuple[th.Tensor, th.Tensor | None]:
        """(l'_t, l''_t) [m, N] of the per-step terms with respect to their log-probability, by
        autograd on ``per_step`` (elementwise, so the second derivative is one more backward); l'' is
        None where the term is linear in the log-probability."""
        with th.enable_grad():
            x = log_prob.detach().requires_grad_()
            (d1,) = th.autograd.grad(self.per_step(x, tasks).sum(), x, create_graph=True)
            if not d1.requires_grad:
                return d1, None
            (d2,) = th.autograd.grad(d1.sum(), x)
        return d1.detach(), d2


def inner_loss(
    log_prob: th.Tensor, old_log_prob: th.Tensor, advantages: th.Tensor, mask: th.Tensor, kind: str
) -> th.Tensor:
    """The adaptation loss per task (see module docstring); ``old_log_prob`` is that of the sampler."""
    return StepLoss(kind, advantages, mask, old_log_prob).per_task(log_prob)


def surrogate_loss(
    log_prob: th.Tensor, old_log_prob: th.Tensor, advantages: th.Tensor, mask: th.Tensor
) -> th.Tensor:
    """TRPO's importance-sampled surrogate, -E[pi_new / pi_old A], per task."""
    return StepLoss("lvc", advantages, mask, old_log_prob).per_task(log_prob)
