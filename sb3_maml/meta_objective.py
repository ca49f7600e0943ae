"""The MAML meta-objective as a function of the meta-parameters theta, and its derivatives.

For tasks i with inner batches D_i^0..D_i^{K-1} and a validation batch D_i' (sampled with the adapted
parameters), the adaptation is theta_i^{k+1} = theta_i^k - alpha grad L_in(theta_i^k; D_i^k),
theta_i^0 = theta, and the outer (TRPO) problem is

    min_theta mean_i surrogate(theta_i^K(theta); D_i')  s.t.  mean_i KL(pi_old || pi_theta_i^K) <= delta.

All tasks are evaluated at once: per-task parameters are a [M, P] tensor, the policy is mapped over
tasks with ``vmap``.

Hessian-vector products of the mean KL. At theta_old the KL's gradient with respect to the adapted
parameters is zero, so its Hessian through the adaptation is exactly J^T F J, with J = d theta'/d theta
= prod_k (I - alpha H_k) (H_k the inner-loss Hessian at step k) and F the Fisher matrix (the KL's
Hessian) at theta'. A product therefore costs two inner-loss HVPs per step and one Fisher-vector
product (Gauss-Newton form, exact at theta_old), on graphs built once at theta_old and reused by every
conjugate-gradient iteration; the inner HVPs are double backprop through the inner step's graph.
With ``first_order`` the inner gradients are constants, J = I and F alone remains.

Subsampled curvature (``cg_subsample < 1``, as TRPO implementations commonly do for the Fisher): the
H_k and F of the products are computed on a random fraction of each task's episodes (at the same
theta^k and theta'_old), on graphs of their own; the gradient, the surrogate and the KL of the line
search stay on the full batches, so an accepted step still satisfies KL <= max_kl exactly. The product
is then exactly the KL Hessian of the same meta-objective restricted to the chosen episodes.
"""

from __future__ import annotations

import torch as th

from sb3_maml.objectives import inner_loss, masked_mean, surrogate_loss
from sb3_maml.policies import MAMLPolicy, gaussian_kl, gaussian_log_prob
from sb3_maml.returns import Batch


def log_prob(policy: MAMLPolicy, params: th.Tensor, batch: Batch) -> th.Tensor:
    """log pi_params(a|s) on a packed batch, [M, N]; params [M, P]."""
    mean, log_std = policy.mean_log_std(params, batch.obs)
    return gaussian_log_prob(mean, log_std, batch.actions)


def inner_step(
    policy: MAMLPolicy,
    params: th.Tensor,
    batch: Batch,
    fast_lr: float,
    kind: str,
    old_log_prob: th.Tensor | None = None,
    create_graph: bool = False,
) -> tuple[th.Tensor, th.Tensor]:
    """One policy-gradient step per task: (params - fast_lr * grad, grad), both [M, P].

    ``old_log_prob`` (the sampler's log-probabilities) defaults to those at ``params`` themselves.
    """
    with th.enable_grad():
        if not params.requires_grad:
            params = params.detach().requires_grad_()
        lp = log_prob(policy, params, batch)
        old = lp.detach() if old_log_prob is None else old_log_prob
        loss = inner_loss(lp, old, batch.advantages, batch.mask, kind).sum()
        (grad,) = th.autograd.grad(loss, params, create_graph=create_graph)
    return params - fast_lr * grad, grad


class MetaObjective:
    """Surrogate loss, mean KL, meta-gradient and KL-Hessian-vector products at ``theta_old``.

    Built as the meta-iteration runs: ``add_inner_batch`` once per inner step (with the batch sampled
    under ``adapted_params``), then ``set_valid_batch``.

    :param policy: the meta-policy (its parameters are not touched; theta is passed explicitly)
    :param theta_old: current meta-parameters [P]
    :param fast_lr: inner step size alpha
    :param inner_loss: ``"lvc"`` or ``"reinforce"``
    :param first_order: drop the second-order terms (inner gradients treated as constants)
    :param cg_subsample: fraction of each task's episodes on which the curvature (the KL-Hessian-vector
        products) is computed; 1.0 is exact, the subset is drawn with the global torch RNG
    """

    def __init__(
        self,
        policy: MAMLPolicy,
        theta_old: th.Tensor,
        fast_lr: float,
        inner_loss: str,
        first_order: bool,
        cg_subsample: float = 1.0,
    ) -> None:
        if not 0 < cg_subsample <= 1:
            raise ValueError(f"cg_subsample must be in (0, 1], got {cg_subsample!r}")
        self.cg_subsample = cg_subsample
        self.policy = policy
        self.fast_lr = fast_lr
        self.inner_loss = inner_loss
        self.first_order = first_order
        self.theta_old = theta_old.detach().clone().requires_grad_()
        self.train_batches: list[Batch] = []
        self.valid_batch: Batch | None = None
        self._inner_old_log_probs: list[th.Tensor] = []
        # (theta^k, grad L_in(theta^k)) per inner step, with graphs for the inner HVPs.
        self._steps: list[tuple[th.Tensor, th.Tensor]] = []
        self._adapted = self.theta_old

    @property
    def adapted_params(self) -> th.Tensor:
        """The current adapted parameters at theta_old (detached), [P] before any step else [M, P]."""
        return self._adapted.detach()

    def add_inner_batch(self, batch: Batch) -> None:
        """Take the next inner step on ``batch`` (sampled with ``adapted_params``), keeping its graph."""
        params = self._adapted
        if params.dim() == 1:
            params = params.expand(batch.obs.shape[0], -1)
        with th.no_grad():  # the sampler's log-probabilities, the constants of the LVC ratio
            self._inner_old_log_probs.append(log_prob(self.policy, params.detach(), batch))
        new_params, grad = inner_step(
            self.policy,
            params,
            batch,
            self.fast_lr,
            self.inner_loss,
            self._inner_old_log_probs[-1],
            create_graph=not self.first_order,
        )
        if self.first_order:
            new_params = params - self.fast_lr * grad.detach()
        self.train_batches.append(batch)
        self._steps.append((params, grad))
        self._adapted = new_params

    def set_valid_batch(self, batch: Batch) -> None:
        """Build the outer loss and the Fisher's graph on the batch sampled with ``adapted_params``."""
        if not self._steps:
            raise ValueError("add at least one inner batch before the validation batch")
        self.valid_batch = batch
        adapted = self._adapted
        with th.no_grad():
            self._old_mean, self._old_log_std = self.policy.mean_log_std(adapted.detach(), batch.obs)
            self._old_log_prob = gaussian_log_prob(self._old_mean, self._old_log_std, batch.actions)
        # The meta-gradient right away, so that the outer loss's graph is freed before the Fisher's.
        loss = self._surrogate(adapted)
        self.loss_old = float(loss.detach())
        (self._gradient,) = th.autograd.grad(loss, self.theta_old, retain_graph=True)
        del loss
        old_log_std = self._old_log_std
        if self.cg_subsample < 1:
            batch = self._subsample_curvature(batch)
        # Gauss-Newton form of the Fisher at theta'_old (the KL's exact Hessian there, see fisher_vp).
        self._adapted_leaf = adapted.detach().requires_grad_()
        self._fisher_mean, _ = self.policy.mean_log_std(self._adapted_leaf, batch.obs)
        # J_mu^T w as a differentiable function of a dummy w: its backward gives J_mu u (the
        # "double-vjp" forward-mode product), reusing this graph (twice as fast as torch.func.jvp here).
        self._fisher_dummy = th.zeros_like(self._fisher_mean, requires_grad=True)
        (self._fisher_vjp,) = th.autograd.grad(
            self._fisher_mean, self._adapted_leaf, grad_outputs=self._fisher_dummy, create_graph=True
        )
        step_weight = batch.mask / batch.mask.sum(1, keepdim=True).clamp(min=1)
        self._fisher_weight = step_weight.unsqueeze(-1) * th.exp(-2 * old_log_std).unsqueeze(-2)

    def _subsample_curvature(self, valid_batch: Batch) -> Batch:
        """Rebuild the inner HVP graphs on episode subsets (freeing the full-batch graphs, whose only
        other use, the gradient, is done) and return the validation subset for the Fisher."""
        steps = []
        for (params, _), batch, old in zip(
            self._steps, self.train_batches, self._inner_old_log_probs, strict=True
        ):
            if self.first_order:  # J = I: no inner curvature to subsample
                steps.append((params.detach(), None))
                continue
            sub, index = batch.subsample_episodes(self.cg_subsample)
            leaf = params.detach().requires_grad_()
            _, grad = inner_step(
                self.policy,
                leaf,
                sub,
                self.fast_lr,
                self.inner_loss,
                th.gather(old, 1, index),
                create_graph=True,
            )
            steps.append((leaf, grad))
        self._steps = steps
        self._adapted = self._adapted.detach()
        return valid_batch.subsample_episodes(self.cg_subsample)[0]

    # --- values ----------------------------------------------------------------------------------
    def _adapt(self, theta: th.Tensor) -> th.Tensor:
        """The adapted parameters [M, P] at any theta, on the stored inner batches (no graph kept)."""
        params = theta.expand(self.valid_batch.obs.shape[0], -1)
        for batch, old in zip(self.train_batches, self._inner_old_log_probs, strict=True):
            params = inner_step(self.policy, params, batch, self.fast_lr, self.inner_loss, old)[0].detach()
        return params

    def _surrogate(self, adapted: th.Tensor) -> th.Tensor:
        v = self.valid_batch
        mean, log_std = self.policy.mean_log_std(adapted, v.obs)
        lp = gaussian_log_prob(mean, log_std, v.actions)
        return surrogate_loss(lp, self._old_log_prob, v.advantages, v.mask).mean()

    def gradient(self) -> th.Tensor:
        """d surrogate / d theta at theta_old, through the adaptation, [P]."""
        return self._gradient

    @th.no_grad()
    def loss_and_kl(self, theta: th.Tensor) -> tuple[float, float]:
        """Surrogate loss and mean KL at any theta (adaptation redone on the same inner batches)."""
        v = self.valid_batch
        mean, log_std = self.policy.mean_log_std(self._adapt(theta.detach()), v.obs)
        lp = gaussian_log_prob(mean, log_std, v.actions)
        loss = surrogate_loss(lp, self._old_log_prob, v.advantages, v.mask).mean()
        kl = masked_mean(gaussian_kl(self._old_mean, self._old_log_std, mean, log_std), v.mask)
        return float(loss), float(kl.mean())

    # --- curvature -------------------------------------------------------------------------------
    def _inner_hvp(self, k: int, vectors: th.Tensor) -> th.Tensor:
        params, grad = self._steps[k]
        (hv,) = th.autograd.grad(grad, params, grad_outputs=vectors, retain_graph=True)
        return hv

    def _jacobian_vp(self, vectors: th.Tensor, transpose: bool) -> th.Tensor:
        """J v (or J^T v) per task with J = prod_k (I - alpha H_k); each factor is symmetric."""
        if self.first_order:
            return vectors
        order = range(len(self._steps) - 1, -1, -1) if transpose else range(len(self._steps))
        for k in order:
            vectors = vectors - self.fast_lr * self._inner_hvp(k, vectors)
        return vectors

    def fisher_vp(self, vectors: th.Tensor) -> th.Tensor:
        """Per-task Hessian of the KL at theta'_old times vectors [M, P].

        For KL(N(mu_old, s_old) || N(mu(theta'), s)) at mu = mu_old, s = s_old it is exactly
        E_s[J_mu^T diag(s^-2) J_mu] on the network's parameters, and 2 I on the log-stds (no cross
        terms): one forward-mode product J_mu u and one backward J_mu^T y on the kept graphs.
        """
        (jmu,) = th.autograd.grad(
            self._fisher_vjp, self._fisher_dummy, grad_outputs=vectors, retain_graph=True
        )
        (fv,) = th.autograd.grad(
            self._fisher_mean, self._adapted_leaf, grad_outputs=jmu * self._fisher_weight, retain_graph=True
        )
        log_std = self.policy.log_std_slice
        fv[:, log_std] += 2.0 * vectors[:, log_std]
        return fv

    def release_curvature(self) -> None:
        """Free the graphs of the HVPs (inner steps, Fisher); values and line search still work."""
        self._steps = [(p.detach(), None if g is None else g.detach()) for p, g in self._steps]
        self._adapted = self._adapted.detach()
        del self._fisher_mean, self._fisher_dummy, self._fisher_vjp

    def kl_hvp(self, vector: th.Tensor) -> th.Tensor:
        """Hessian of the mean KL with respect to theta at theta_old, times a vector [P]."""
        per_task = vector.detach().expand(self._adapted.shape[0], -1)
        jv = self._jacobian_vp(per_task, transpose=False)
        return self._jacobian_vp(self.fisher_vp(jv), transpose=True).mean(0)
