"""One interface for every derivative MAML-TRPO takes, with two implementations chosen once per policy.

``Derivatives`` gives, for per-task parameters [M, P] on a packed ``Batch``:

- ``gradient(params, batch, loss, keep, outputs)``: the per-task gradient of a ``StepLoss`` (only the
  entries ``outputs`` where given, 0 elsewhere), the log-probabilities and action means of the pass and,
  with ``keep``, the loss's Hessian-vector product there (what the meta-gradient's Jacobian and the KL's
  Hessian through the adaptation are made of);
- ``fisher(params, obs, weight, dtype)``: v -> F v, the Hessian of the weighted KL at ``params``;
- ``mean(params, obs)``: the action means, by the same forward as ``gradient``'s.

``MLPDerivatives`` (``closed_form``) computes them in closed form for MLPs of Linear and ReLU /
Tanh / Identity layers (the paper's policy), on layer outputs alone, and can run its products in a lower
precision; ``AutogradDerivatives`` (``autograd``) does the same by autograd on kept graphs for any policy.
``derivatives_for`` (this package's ``__init__``) picks the closed form where the policy allows it. The
tests check the two against each other and against finite differences.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import torch as th

from sb3_maml.common.batch import Batch
from sb3_maml.common.losses import StepLoss


class Curvature(Protocol):
    """v [M, P] -> H v of one loss at the parameters of its gradient pass; with ``outputs`` (bool [P])
    only those entries of H v, 0 elsewhere (the closed form then skips the rest, as it skips the
    parameter groups where v is 0: an inner step that adapts one block needs no more)."""

    def __call__(self, vectors: th.Tensor, outputs: th.Tensor | None = None) -> th.Tensor: ...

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

    def gradient(
        self,
        params: th.Tensor,
        batch: Batch,
        loss: StepLoss,
        keep: bool = False,
        outputs: th.Tensor | None = None,
    ) -> Gradient: ...

    def fisher(
        self, params: th.Tensor, obs: th.Tensor, weight: th.Tensor, dtype: th.dtype | None = None
    ) -> Callable[[th.Tensor], th.Tensor]: ...

    def mean(self, params: th.Tensor, obs: th.Tensor) -> th.Tensor: ...
