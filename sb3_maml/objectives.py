"""The per-task losses of MAML-TRPO, as functions of log-probabilities on a packed ``Batch``.

Each returns one value per task, [M]: a mean over that task's valid steps.

Inner losses (Rothfuss et al. 2019, "ProMP", section 4):

- ``"reinforce"``: L = -E[log pi_theta(a|s) A], the log-likelihood form used by Finn et al. 2017 and
  pytorch-maml-rl. Its gradient is the policy gradient, but its Hessian, E[grad^2 log pi A], misses
  the term E[grad log pi grad log pi^T A] that comes from the samples depending on theta, so the
  meta-gradient through the inner step is biased.
- ``"lvc"`` (low variance curvature): L = -E[pi_theta(a|s) / pi_theta_old(a|s) A], with pi_theta_old the
  policy that sampled the batch (ProMP writes it as a stop-gradient of pi_theta at theta_old). At
  theta_old the ratio is exactly 1, so value and gradient equal REINFORCE's; its Hessian
  E[(grad^2 log pi + grad log pi grad log pi^T) A] keeps the missing term per step (dropping only the
  cross-time terms, which is what makes its variance low). Using the stored old log-probabilities
  rather than a literal stop-gradient makes the loss an ordinary function of theta (an importance-
  sampled estimate away from theta_old), so its derivatives can be checked by finite differences.
"""

from __future__ import annotations

import torch as th

INNER_LOSSES = ("lvc", "reinforce")


def masked_mean(x: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Mean over dim 1 of x [M, N] where mask is 1; [M]."""
    return (x * mask).sum(1) / mask.sum(1).clamp(min=1)


def inner_loss(
    log_prob: th.Tensor, old_log_prob: th.Tensor, advantages: th.Tensor, mask: th.Tensor, kind: str
) -> th.Tensor:
    """The adaptation loss per task (see module docstring); ``old_log_prob`` is that of the sampler."""
    if kind == "lvc":
        weight = th.exp(log_prob - old_log_prob)
    elif kind == "reinforce":
        weight = log_prob
    else:
        raise ValueError(f"inner_loss must be one of {INNER_LOSSES}, got {kind!r}")
    return -masked_mean(weight * advantages, mask)


def surrogate_loss(
    log_prob: th.Tensor, old_log_prob: th.Tensor, advantages: th.Tensor, mask: th.Tensor
) -> th.Tensor:
    """TRPO's importance-sampled surrogate, -E[pi_new / pi_old A], per task."""
    return -masked_mean(th.exp(log_prob - old_log_prob) * advantages, mask)
