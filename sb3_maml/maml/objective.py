"""The MAML meta-objective as a function of the meta-parameters theta, and its derivatives.

For tasks i with inner batches D_i^0..D_i^{K-1} and a validation batch D_i' (sampled with the adapted
parameters), the adaptation is theta_i^{k+1} = theta_i^k - alpha grad L_in(theta_i^k; D_i^k),
theta_i^0 = theta (``InnerLoop``; alpha a float or per-parameter), and the outer (TRPO) problem is

    min_theta mean_i surrogate(theta_i^K(theta); D_i')  s.t.  mean_i KL(pi_old || pi_theta_i^K) <= delta.

(means over the tasks with data: a task whose episodes were all dropped as non-finite is left out).

Hessian-vector products of the mean KL. At theta_old the KL's gradient with respect to the adapted
parameters is zero, so its Hessian through the adaptation is exactly J^T F J, with J = d theta'/d theta
= prod_k (I - alpha H_k) (H_k the inner-loss Hessian at step k; I - diag(alpha) H_k with per-parameter
alpha) and F the Fisher matrix (the KL's Hessian) at theta'. A product therefore costs two inner-loss HVPs
per step and one Fisher-vector product (Gauss-Newton form, exact at theta_old), on what the inner steps
kept at theta_old, reused by every conjugate-gradient iteration. With ``first_order`` the inner
gradients are constants, J = I and F alone remains. Every derivative comes from the inner loop's one
``Derivatives`` engine.

Data-parallel (``ranks``, see ``distributed``): each rank holds a block of the meta-batch's tasks; the
task weights count the tasks with data on all ranks, and the gradient, every KL-Hessian-vector product
and the line search's loss and KL are summed over ranks, so every rank sees the whole meta-batch's.

Subsampled curvature (``cg_subsample < 1``, as TRPO implementations commonly do for the Fisher): the
H_k and F of the products are computed on a random fraction of each task's episodes (at the same
theta^k and theta'_old); the gradient, the surrogate and the KL of the line search stay on the full
batches, so an accepted step still satisfies KL <= max_kl exactly. The product is then exactly the KL
Hessian of the same meta-objective restricted to the chosen episodes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch as th

from sb3_maml.common.batch import Batch, task_weights
from sb3_maml.common.derivatives.interface import Curvature
from sb3_maml.common.distributed import Ranks
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.losses import StepLoss, masked_mean, surrogate_loss
from sb3_maml.common.policies import gaussian_kl, gaussian_log_prob


class MetaObjective:
    """Surrogate loss, mean KL, meta-gradient and KL-Hessian-vector products at ``theta_old``: a value
    built from the inner loop, theta_old, the inner steps taken from it and the validation batch.

    With no inner step the objective is multi-task TRPO's (theta' = theta): the MAML paper's
    "pretrained" baseline.

    :param inner_loop: the inner loop that took ``steps`` (its engine gives every derivative)
    :param theta_old: current meta-parameters [P]
    :param steps: the inner steps from theta_old, in order, each on the batch sampled where it started
        (kept curvature needed unless ``first_order``)
    :param valid_batch: the batch sampled with the last step's adapted parameters
    :param first_order: drop the second-order terms (inner gradients treated as constants)
    :param cg_subsample: fraction of each task's episodes on which the curvature (the KL-Hessian-vector
        products) is computed; 1.0 is exact
    :param curvature_dtype: dtype of the KL-Hessian-vector products (closed-form engine only), e.g.
        ``th.bfloat16``; None: the policy's. Gradient, surrogate and line search keep the policy's
    :param ranks: the data-parallel ranks the meta-batch is split across (default: this process alone)
    :param curvature_keys: per batch (the inner steps', then the validation one) uniform keys [M, B]
        choosing the curvature episodes (``Batch.subsample_episodes``); None: the global torch RNG
    """

    def __init__(
        self,
        inner_loop: InnerLoop,
        theta_old: th.Tensor,
        steps: Sequence[InnerStep],
        valid_batch: Batch,
        first_order: bool = False,
        cg_subsample: float = 1.0,
        curvature_dtype: th.dtype | None = None,
        ranks: Ranks | None = None,
        curvature_keys: Sequence[th.Tensor] | None = None,
    ) -> None:
        if not first_order and any(step.curvature is None for step in steps):
            raise ValueError("second-order MAML needs inner steps taken with keep_curvature=True")
        self.inner_loop = inner_loop
        self.engine = inner_loop.derivatives
        self.theta_old = theta_old.detach().clone()
        self.steps = list(steps)
        self.valid_batch = valid_batch
        self.first_order = first_order
        self.ranks = ranks = Ranks() if ranks is None else ranks
        n_tasks = valid_batch.obs.shape[0]
        self.task_weight = task_weights([*(step.batch for step in steps), valid_batch], ranks)
        adapted = steps[-1].adapted if steps else self.theta_old.expand(n_tasks, -1)
        self.adapted_params = adapted
        # Second order: every step kept its curvature (checked above).
        curvatures: list[Curvature] = (
            [] if first_order else [step.curvature for step in steps if step.curvature is not None]
        )
        for step in self.steps:  # the objective owns the curvature now: one copy, converted in place
            step.curvature = None

        # The meta-gradient J^T (d surrogate / d theta'), on the full batches; the pass also gives the
        # sampling policies' means and log-probabilities, which the surrogate's ratio and the line
        # search's KL compare to (at theta_old the adapted policy is the sampling policy: ratio 1).
        v = valid_batch
        surrogate = StepLoss("lvc", v.advantages, v.mask, None, scale=self.task_weight)
        pass_ = self.engine.gradient(adapted, v, surrogate)
        self._old_mean, self._old_log_prob = pass_.mean, pass_.log_prob
        self._old_log_std = adapted[:, self.engine.log_std_slice]
        self._curvatures = curvatures
        self._gradient = ranks.task_sum(self._jacobian_vp(pass_.grad, transpose=True))
        self._fast_lr_gradient = ranks.task_sum(self._step_size_gradient(pass_.grad))
        ones = th.ones_like(self._old_log_prob)
        (self.loss_old,) = self._task_mean([surrogate_loss(ones, ones, v.advantages, v.mask)]).tolist()

        curvature_batch = v
        if cg_subsample < 1:
            keys: list[th.Tensor | None] = (
                [None] * (len(steps) + 1) if curvature_keys is None else list(curvature_keys)
            )
            if len(keys) != len(steps) + 1:
                raise ValueError(
                    f"curvature_keys needs one entry per batch ({len(steps) + 1}), got {len(keys)}"
                )
            curvature_batch = self._subsample_curvature(cg_subsample, keys)
        if curvature_dtype is not None:  # the products of the conjugate gradient only
            for k, c in enumerate(self._curvatures):  # one at a time: both copies never all coexist
                self._curvatures[k] = c.to(curvature_dtype)
        weight = curvature_batch.mask / curvature_batch.mask.sum(1, keepdim=True).clamp(min=1)
        self._fisher: Callable[[th.Tensor], th.Tensor] | None = self.engine.fisher(
            adapted, curvature_batch.obs, weight, curvature_dtype
        )

    def _subsample_curvature(self, fraction: float, keys: list[th.Tensor | None]) -> Batch:
        """Rebuild the inner Hessian products on episode subsets (at the same theta^k; the full-batch
        ones, whose only other use, the gradient, is done, are freed) and return the validation
        subset for the Fisher."""
        if not self.first_order:  # J = I otherwise: no inner curvature to subsample
            curvatures: list[Curvature] = []
            for step, step_keys in zip(self.steps, keys, strict=False):
                self._curvatures.pop(0)
                step.curvature = None
                sub, index = step.batch.subsample_episodes(fraction, step_keys)
                old = th.gather(step.old_log_prob, 1, index)
                curvature = self.inner_loop.step(step.params, sub, old, keep_curvature=True).curvature
                assert curvature is not None  # kept: keep_curvature=True
                curvatures.append(curvature)
            self._curvatures = curvatures
        return self.valid_batch.subsample_episodes(fraction, keys[-1])[0]

    def _task_mean(self, per_task: Sequence[th.Tensor]) -> th.Tensor:
        """The task-weighted means over the meta-batch of per-task values (each [M]), in float64, summed
        in task order (``Ranks.task_sum``)."""
        columns = th.stack([x.detach().to(th.float64) for x in per_task], dim=1)
        return self.ranks.task_sum(columns * self.task_weight.to(th.float64)[:, None])

    def _step_size_gradient(self, outer: th.Tensor) -> th.Tensor:
        """Each task's d surrogate / d alpha [M, P] per parameter from d surrogate / d theta^K [M, P]:
        theta^{k+1} depends on alpha through -alpha * g_k, whose effect reaches theta^K through the later
        steps' Jacobians."""
        total = th.zeros_like(outer)
        for k in range(len(self.steps) - 1, -1, -1):
            total = total - self.steps[k].gradient * outer
            if k > 0 and not self.first_order:
                outer = self._step_jacobian_vp(k, outer, transpose=True)
        return total

    # --- values ----------------------------------------------------------------------------------
    def gradient(self) -> th.Tensor:
        """d surrogate / d theta at theta_old, through the adaptation, [P]."""
        return self._gradient

    def fast_lr_gradient(self) -> th.Tensor:
        """d surrogate / d alpha at theta_old, one entry per parameter [P] (their sum is the derivative in a
        scalar alpha): what Meta-SGD steps the step sizes with."""
        return self._fast_lr_gradient

    @th.no_grad()
    def loss_and_kl(self, theta: th.Tensor) -> tuple[float, float]:
        """Surrogate loss and mean KL at any theta (adaptation redone on the same inner batches)."""
        v = self.valid_batch
        adapted = self.inner_loop.adapt(theta.detach(), self.steps)
        if adapted.dim() == 1:
            adapted = adapted.expand(v.obs.shape[0], -1)
        mean, log_std = self.engine.mean(adapted, v.obs), adapted[:, self.engine.log_std_slice]
        lp = gaussian_log_prob(mean, log_std, v.actions)
        loss = surrogate_loss(lp, self._old_log_prob, v.advantages, v.mask)
        kl = masked_mean(gaussian_kl(self._old_mean, self._old_log_std, mean, log_std), v.mask)
        loss, kl = self._task_mean([loss, kl]).tolist()
        return loss, kl

    # --- curvature -------------------------------------------------------------------------------
    def _jacobian_vp(self, vectors: th.Tensor, transpose: bool) -> th.Tensor:
        """J v (or J^T v) per task with J = prod_k (I - alpha H_k)."""
        if self.first_order:
            return vectors
        order = range(len(self._curvatures) - 1, -1, -1) if transpose else range(len(self._curvatures))
        for k in order:
            vectors = self._step_jacobian_vp(k, vectors, transpose)
        return vectors

    def _step_jacobian_vp(self, k: int, vectors: th.Tensor, transpose: bool) -> th.Tensor:
        """(I - diag(alpha) H_k) v, or its transpose (I - H_k diag(alpha)) v (H_k is symmetric)."""
        return self.inner_loop.jacobian_vp(self._curvatures[k], vectors, transpose)

    def fisher_vp(self, vectors: th.Tensor) -> th.Tensor:
        """Per-task Hessian of the KL at theta'_old times vectors [M, P]."""
        assert self._fisher is not None, "the curvature was released (release_curvature)"
        return self._fisher(vectors)

    def release_curvature(self) -> None:
        """Free what the Hessian products read (inner steps' curvature, Fisher); values and the line
        search still work."""
        self._curvatures = []
        for step in self.steps:
            step.curvature = None
        self._fisher = None

    def kl_hvp(self, vector: th.Tensor) -> th.Tensor:
        """Hessian of the mean KL with respect to theta at theta_old, times a vector [P]."""
        per_task = vector.detach().expand(self.adapted_params.shape[0], -1)
        jv = self._jacobian_vp(per_task, transpose=False)
        return self.ranks.task_sum(
            self.task_weight[:, None] * self._jacobian_vp(self.fisher_vp(jv), transpose=True)
        )
