"""ProMP's meta-objective (Rothfuss et al. 2019, "ProMP: Proximal Meta-Policy Search", Eq. 12) as a function
of the meta-parameters theta, with its exact gradient through the inner steps.

For tasks i with inner batches D_i^0..D_i^{K-1}, all sampled with theta_old's adaptation, and a validation
batch D_i' sampled with the adapted theta'_old, the adaptation from any theta is the same inner loop
(``InnerLoop``: the LVC step, its ratio taken against the sampling policy of each batch) and

    L(theta) = mean_i clip_loss(theta_i^K(theta); D_i') + (1/K) sum_k eta_k mean_i KL_k,i(theta_i^k)

with clip_loss PPO's clipped surrogate -E[min(r A, clip(r, 1 - eps, 1 + eps) A)], r the adapted policy's
likelihood ratio to the policy that sampled D_i', and KL_k,i the mean over D_i^k's states of
KL(pi_{theta_old,i^k} || pi_{theta_i^k}): the penalty that keeps each pre-adaptation policy near the one
that sampled its batch, so that the inner step's importance weights stay close to 1 over ProMP's several
optimisation epochs. The gradient runs backwards through the steps: v_K = d clip_loss / d theta^K,
v_k = J_k^T v_{k+1} + (eta_k / K) d KL_k / d theta^k with J_k = I - alpha H_k (``InnerLoop.jacobian_vp``
on the curvature the redone inner steps keep), and the gradient is the task sum of v_0. At theta =
theta_old the penalty's gradient is 0 and the ratio 1, so the first gradient is MAML's meta-gradient of the
same batches (a test checks it). Data-parallel, the task sums run over every rank's tasks
(``Ranks.task_sum``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch as th

from sb3_maml.common.batch import Batch, task_weights
from sb3_maml.common.distributed import Ranks
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.losses import StepLoss, masked_mean
from sb3_maml.common.policies import MAMLPolicy, gaussian_kl, gaussian_log_prob


@dataclass
class ProMPEvaluation:
    """The objective at one theta: ``loss`` (clipped surrogate plus penalty), ``surrogate`` (the clipped
    surrogate alone), ``inner_kls`` (the task-mean KL of each inner step), ``clip_fraction`` (of the
    validation steps whose ratio is outside the clip range) and, if asked for, ``gradient`` [P]."""

    loss: float
    surrogate: float
    inner_kls: list[float]
    clip_fraction: float
    gradient: th.Tensor | None


class ProMPObjective:
    """ProMP's objective on one meta-iteration's batches (see module docstring).

    :param inner_loop: the inner loop that took ``steps`` (its engine gives the outer gradient)
    :param policy: the meta-policy, whose ``mean_log_std`` gives the penalty's gradient by autograd
    :param theta_old: the meta-parameters that sampled every batch [P]
    :param steps: the inner steps taken from theta_old, in order, each on the batch sampled where it started
    :param valid_batch: the batch sampled with the last step's adapted parameters
    :param clip_range: PPO's epsilon
    :param inner_kl_coef: eta_k, one per inner step
    :param ranks: the data-parallel ranks the meta-batch is split across (default: this process alone)
    """

    def __init__(
        self,
        inner_loop: InnerLoop,
        policy: MAMLPolicy,
        theta_old: th.Tensor,
        steps: Sequence[InnerStep],
        valid_batch: Batch,
        clip_range: float,
        inner_kl_coef: Sequence[float],
        ranks: Ranks | None = None,
    ) -> None:
        if len(inner_kl_coef) != len(steps):
            raise ValueError(
                f"inner_kl_coef needs one entry per inner step ({len(steps)}), got {len(inner_kl_coef)}"
            )
        self.inner_loop, self.policy = inner_loop, policy
        self.engine = inner_loop.derivatives
        self.theta_old = theta_old.detach().clone()
        self.steps, self.valid_batch = list(steps), valid_batch
        self.clip_range = float(clip_range)
        self.inner_kl_coef = [float(c) for c in inner_kl_coef]
        self.ranks = ranks = Ranks() if ranks is None else ranks
        self.task_weight = task_weights([*(step.batch for step in steps), valid_batch], ranks)
        n_tasks = valid_batch.obs.shape[0]
        adapted = steps[-1].adapted if steps else self.theta_old.expand(n_tasks, -1)
        log_std = self.engine.log_std_slice
        with th.no_grad():  # the sampling policies: of the validation batch, and of each inner batch
            mean = self.engine.mean(adapted, valid_batch.obs)
            self._valid_old_log_prob = gaussian_log_prob(mean, adapted[:, log_std], valid_batch.actions)
            self._old_dists = [
                (self.engine.mean(step.params, step.batch.obs), step.params[:, log_std])
                for step in self.steps
            ]

    def _task_mean(self, per_task: th.Tensor) -> float:
        return float(self.ranks.task_sum(per_task.detach().to(th.float64) * self.task_weight.to(th.float64)))

    def _inner_kl(self, k: int, params: th.Tensor, need_gradient: bool) -> tuple[th.Tensor, th.Tensor | None]:
        """Per task KL_k at ``params`` [M, P] (theta^k), and its gradient there (task-weighted) if asked."""
        batch, (old_mean, old_log_std) = self.steps[k].batch, self._old_dists[k]
        with th.enable_grad():
            leaf = params.detach().requires_grad_(need_gradient)
            mean, log_std = self.policy.mean_log_std(leaf, batch.obs)
            kl = masked_mean(gaussian_kl(old_mean, old_log_std, mean, log_std), batch.mask)
            if not need_gradient:
                return kl.detach(), None
            (grad,) = th.autograd.grad((kl * self.task_weight).sum(), leaf)
        return kl.detach(), grad

    def evaluate(self, theta: th.Tensor, need_gradient: bool = True) -> ProMPEvaluation:
        """The objective at ``theta`` [P] (the adaptation redone on the same inner batches), its gradient."""
        n_steps = len(self.steps)
        params = theta.detach().expand(self.valid_batch.obs.shape[0], -1)
        # At theta_old the adaptation is the one the iteration took: its steps (with their curvature, when
        # kept) are reused rather than redone.
        reuse = th.equal(theta.detach(), self.theta_old) and all(s.curvature is not None for s in self.steps)
        redone, kls, kl_grads = [], [], []
        for k, step in enumerate(self.steps):
            kl, grad = self._inner_kl(k, params, need_gradient)
            kls.append(kl)
            kl_grads.append(grad)
            if reuse:
                redone.append(step)
            else:
                redone.append(
                    self.inner_loop.step(params, step.batch, step.old_log_prob, keep_curvature=need_gradient)
                )
            params = redone[-1].adapted
        v = self.valid_batch
        loss = StepLoss(
            "clip", v.advantages, v.mask, self._valid_old_log_prob, self.task_weight, self.clip_range
        )
        gradient = None
        if need_gradient:
            pass_ = self.engine.gradient(params, v, loss)
            log_prob, outer = pass_.log_prob, pass_.grad
            for k in range(n_steps - 1, -1, -1):  # v_k = J_k^T v_{k+1} + (eta_k / K) d KL_k / d theta^k
                curvature = redone[k].curvature
                assert curvature is not None  # kept: need_gradient
                outer = self.inner_loop.jacobian_vp(curvature, outer, transpose=True)
                grad = kl_grads[k]
                assert grad is not None
                outer = outer + (self.inner_kl_coef[k] / n_steps) * grad
            gradient = self.ranks.task_sum(outer)
        else:
            with th.no_grad():
                mean = self.engine.mean(params, v.obs)
                log_prob = gaussian_log_prob(mean, params[:, self.engine.log_std_slice], v.actions)
        surrogate = float(self.ranks.task_sum(loss.per_task(log_prob).detach().to(th.float64)))
        inner_kls = [self._task_mean(kl) for kl in kls]
        penalty = sum(c * kl for c, kl in zip(self.inner_kl_coef, inner_kls, strict=True)) / max(n_steps, 1)
        ratio = th.exp(log_prob - self._valid_old_log_prob)
        outside = ((ratio - 1).abs() > self.clip_range).to(v.mask.dtype)
        clip_fraction = self._task_mean(masked_mean(outside, v.mask))
        return ProMPEvaluation(surrogate + penalty, surrogate, inner_kls, clip_fraction, gradient)
