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

The derivatives come from ``sb3_maml.curvature`` (closed form, on the layer outputs alone) when the
policy is a plain MLP of ReLU / Tanh / Identity layers, and from autograd on kept graphs otherwise;
the meta-gradient is J^T (d surrogate / d theta') with the same J in both cases.

Subsampled curvature (``cg_subsample < 1``, as TRPO implementations commonly do for the Fisher): the
H_k and F of the products are computed on a random fraction of each task's episodes (at the same
theta^k and theta'_old), on graphs of their own; the gradient, the surrogate and the KL of the line
search stay on the full batches, so an accepted step still satisfies KL <= max_kl exactly. The product
is then exactly the KL Hessian of the same meta-objective restricted to the chosen episodes.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch as th

from sb3_maml.curvature import HessianProduct, MLPDerivatives
from sb3_maml.objectives import INNER_LOSSES, inner_loss, masked_mean, surrogate_loss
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
    under ``adapted_params``), then ``set_valid_batch``. With no inner batch the objective is
    multi-task TRPO's (theta' = theta): the MAML paper's "pretrained" baseline.

    :param policy: the meta-policy (its parameters are not touched; theta is passed explicitly)
    :param theta_old: current meta-parameters [P]
    :param fast_lr: inner step size alpha
    :param inner_loss: ``"lvc"`` or ``"reinforce"``
    :param first_order: drop the second-order terms (inner gradients treated as constants)
    :param cg_subsample: fraction of each task's episodes on which the curvature (the KL-Hessian-vector
        products) is computed; 1.0 is exact, the subset is drawn with the global torch RNG
    :param analytic: closed-form derivatives (``sb3_maml.curvature``); None: where the policy allows
        them, False: autograd on kept graphs (any policy), True: required
    :param curvature_dtype: dtype of the KL-Hessian-vector products (closed-form path only), e.g.
        ``th.bfloat16``; None: the policy's. Gradient, surrogate and line search keep the policy's
    """

    def __init__(
        self,
        policy: MAMLPolicy,
        theta_old: th.Tensor,
        fast_lr: float,
        inner_loss: str,
        first_order: bool,
        cg_subsample: float = 1.0,
        analytic: bool | None = None,
        curvature_dtype: th.dtype | None = None,
    ) -> None:
        if not 0 < cg_subsample <= 1:
            raise ValueError(f"cg_subsample must be in (0, 1], got {cg_subsample!r}")
        if inner_loss not in INNER_LOSSES:
            raise ValueError(f"inner_loss must be one of {INNER_LOSSES}, got {inner_loss!r}")
        self._derivatives = None if analytic is False else MLPDerivatives.for_policy(policy)
        if analytic and self._derivatives is None:
            raise ValueError("analytic derivatives need an MLP of Linear and ReLU / Tanh / Identity layers")
        if curvature_dtype is not None and self._derivatives is None:
            raise ValueError(
                "curvature_dtype needs the closed-form derivatives (an MLP of Linear and ReLU / Tanh / "
                f"Identity layers), got a {type(policy).__name__} with other modules"
            )
        self.curvature_dtype = curvature_dtype
        self.cg_subsample = cg_subsample
        self.policy = policy
        self.fast_lr = fast_lr
        self.inner_loss = inner_loss
        self.first_order = first_order
        self.theta_old = theta_old.detach().clone()
        self.train_batches: list[Batch] = []
        self.valid_batch: Batch | None = None
        self._inner_old_log_probs: list[th.Tensor] = []
        self._points: list[th.Tensor] = []  # theta^k at theta_old, [M, P]
        self._curvatures: list[Callable[[th.Tensor], th.Tensor]] = []  # v -> H_k v per inner step
        self._adapted = self.theta_old

    @property
    def analytic(self) -> bool:
        """Whether the closed-form derivatives are used."""
        return self._derivatives is not None

    @property
    def adapted_params(self) -> th.Tensor:
        """The current adapted parameters at theta_old (detached), [P] before any step else [M, P]."""
        return self._adapted

    # --- derivatives of the inner loss, either way -----------------------------------------------
    def _inner_derivatives(self, batch: Batch, old: th.Tensor | list[th.Tensor]):
        """(l', l'') of the inner loss sum_m L_in,m per step, for ``MLPDerivatives.gradient``. ``old``
        as a list: the batch was sampled at these very parameters, so the ratio is 1 and the pass's
        log-probabilities, appended to the list, are the sampler's."""
        weight = batch.advantages * batch.mask / batch.mask.sum(1, keepdim=True).clamp(min=1)

        def derivatives(log_prob: th.Tensor, tasks: slice) -> tuple[th.Tensor, th.Tensor | None]:
            if isinstance(old, list):
                old.append(log_prob)
                ratio = None
            else:
                ratio = th.exp(log_prob - old[tasks])
            if self.inner_loss == "reinforce":
                return -weight[tasks], None
            d1 = -weight[tasks] if ratio is None else -weight[tasks] * ratio
            return d1, d1

        return derivatives

    def _inner_gradient(
        self, params: th.Tensor, batch: Batch, old: th.Tensor | None, curvature: bool
    ) -> tuple[th.Tensor, Callable[[th.Tensor], th.Tensor] | None, th.Tensor]:
        """grad L_in at ``params`` per task [M, P], (if asked) v -> H v there, and the sampler's
        log-probabilities ``old`` (for None: those at ``params``, where the batch was sampled)."""
        if self._derivatives is not None:
            record: list[th.Tensor] = []
            derivatives = self._inner_derivatives(batch, record if old is None else old)
            grad, kept = self._derivatives.gradient(
                params, batch.obs, batch.actions, derivatives, keep=curvature
            )
            old = th.cat(record) if old is None else old
            return grad, (HessianProduct(self._derivatives, kept) if curvature else None), old
        if old is None:
            with th.no_grad():
                old = log_prob(self.policy, params, batch)
        leaf = params.detach().requires_grad_()
        _, grad = inner_step(self.policy, leaf, batch, 1.0, self.inner_loss, old, create_graph=curvature)
        if not curvature:
            return grad.detach(), None, old

        def hvp(vectors: th.Tensor) -> th.Tensor:
            return th.autograd.grad(grad, leaf, grad_outputs=vectors, retain_graph=True)[0]

        return grad.detach(), hvp, old

    def add_inner_batch(self, batch: Batch) -> None:
        """Take the next inner step on ``batch`` (sampled with ``adapted_params``), keeping what its
        Hessian-vector products need."""
        params = self._adapted
        if params.dim() == 1:
            params = params.expand(batch.obs.shape[0], -1)
        grad, curvature, old = self._inner_gradient(params, batch, None, curvature=not self.first_order)
        self._inner_old_log_probs.append(old)
        self.train_batches.append(batch)
        self._points.append(params)
        self._curvatures.append(curvature)
        self._adapted = (params - self.fast_lr * grad).detach()

    def set_valid_batch(self, batch: Batch) -> None:
        """The surrogate, its meta-gradient and the Fisher's data on the batch sampled with
        ``adapted_params``."""
        self.valid_batch = batch
        if self._adapted.dim() == 1:  # no inner step (num_inner_steps=0): theta' = theta for every task
            self._adapted = self._adapted.expand(batch.obs.shape[0], -1)
        adapted = self._adapted
        # The meta-gradient J^T (d surrogate / d theta'), on the full batches; and the sampling policies'
        # means and log-probabilities, which the surrogate's ratio and the line search's KL compare to.
        self._gradient = self._jacobian_vp(self._surrogate_gradient(adapted), transpose=True).sum(0)
        # At theta_old the adapted policy is the sampling policy: the ratio is 1.
        ones = th.ones_like(self._old_log_prob)
        self.loss_old = float(surrogate_loss(ones, ones, batch.advantages, batch.mask).mean())
        if self.cg_subsample < 1:
            batch = self._subsample_curvature(batch)
        if self.curvature_dtype is not None:  # the products of the conjugate gradient only
            for k, c in enumerate(self._curvatures):  # one at a time: both copies never all coexist
                self._curvatures[k] = None if c is None else c.to(self.curvature_dtype)
        weight = batch.mask / batch.mask.sum(1, keepdim=True).clamp(min=1)
        if self._derivatives is not None:
            self._fisher = partial(
                self._derivatives.fisher_vp,
                self._derivatives.fisher(adapted, batch.obs, weight, self.curvature_dtype),
            )
        else:
            self._fisher = _AutogradFisher(self.policy, adapted, batch.obs, weight, self._old_log_std)

    def _surrogate_gradient(self, adapted: th.Tensor) -> th.Tensor:
        """d surrogate / d theta' per task at theta'_old, [M, P]; sets the sampling policies' means,
        log-stds and log-probabilities on the validation batch (the surrogate's constants)."""
        v = self.valid_batch
        if self._derivatives is not None:
            weight = v.advantages * v.mask / v.mask.sum(1, keepdim=True).clamp(min=1) / v.mask.shape[0]
            means: list[th.Tensor] = []
            log_probs: list[th.Tensor] = []

            def derivatives(lp: th.Tensor, tasks: slice) -> tuple[th.Tensor, None]:
                log_probs.append(lp)  # at the sampler's parameters: the sampler's, the ratio is 1
                return -weight[tasks], None

            grad = self._derivatives.gradient(adapted, v.obs, v.actions, derivatives, means=means)[0]
            self._old_mean, self._old_log_prob = th.cat(means), th.cat(log_probs)
            self._old_log_std = adapted[:, self.policy.log_std_slice]
            return grad
        with th.no_grad():
            self._old_mean, self._old_log_std = self.policy.mean_log_std(adapted, v.obs)
            self._old_log_prob = gaussian_log_prob(self._old_mean, self._old_log_std, v.actions)
        leaf = adapted.detach().requires_grad_()
        with th.enable_grad():
            return th.autograd.grad(self._surrogate(leaf), leaf)[0]

    def _subsample_curvature(self, valid_batch: Batch) -> Batch:
        """Rebuild the inner Hessian products on episode subsets (at the same theta^k; the full-batch
        ones, whose only other use, the gradient, is done, are freed) and return the validation
        subset for the Fisher."""
        if not self.first_order:  # J = I otherwise: no inner curvature to subsample
            curvatures = []
            for params, batch, old in zip(
                self._points, self.train_batches, self._inner_old_log_probs, strict=True
            ):
                self._curvatures.pop(0)
                sub, index = batch.subsample_episodes(self.cg_subsample)
                curvatures.append(
                    self._inner_gradient(params, sub, th.gather(old, 1, index), curvature=True)[1]
                )
            self._curvatures = curvatures
        return valid_batch.subsample_episodes(self.cg_subsample)[0]

    # --- values ----------------------------------------------------------------------------------
    def _adapt(self, theta: th.Tensor) -> th.Tensor:
        """The adapted parameters [M, P] at any theta, on the stored inner batches."""
        params = theta.expand(self.valid_batch.obs.shape[0], -1)
        for batch, old in zip(self.train_batches, self._inner_old_log_probs, strict=True):
            params = params - self.fast_lr * self._inner_gradient(params, batch, old, curvature=False)[0]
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
        adapted = self._adapt(theta.detach())
        if self._derivatives is not None:
            mean, log_std = self._derivatives.mean(adapted, v.obs), adapted[:, self.policy.log_std_slice]
        else:
            mean, log_std = self.policy.mean_log_std(adapted, v.obs)
        lp = gaussian_log_prob(mean, log_std, v.actions)
        loss = surrogate_loss(lp, self._old_log_prob, v.advantages, v.mask).mean()
        kl = masked_mean(gaussian_kl(self._old_mean, self._old_log_std, mean, log_std), v.mask)
        return float(loss), float(kl.mean())

    # --- curvature -------------------------------------------------------------------------------
    def _jacobian_vp(self, vectors: th.Tensor, transpose: bool) -> th.Tensor:
        """J v (or J^T v) per task with J = prod_k (I - alpha H_k); each factor is symmetric."""
        if self.first_order:
            return vectors
        order = range(len(self._curvatures) - 1, -1, -1) if transpose else range(len(self._curvatures))
        for k in order:
            vectors = vectors - self.fast_lr * self._curvatures[k](vectors)
        return vectors

    def fisher_vp(self, vectors: th.Tensor) -> th.Tensor:
        """Per-task Hessian of the KL at theta'_old times vectors [M, P] (see ``_AutogradFisher``)."""
        return self._fisher(vectors)

    def release_curvature(self) -> None:
        """Free what the Hessian products read (inner steps, Fisher); values and line search still work."""
        self._curvatures = []
        self._fisher = None

    def kl_hvp(self, vector: th.Tensor) -> th.Tensor:
        """Hessian of the mean KL with respect to theta at theta_old, times a vector [P]."""
        per_task = vector.detach().expand(self._adapted.shape[0], -1)
        jv = self._jacobian_vp(per_task, transpose=False)
        return self._jacobian_vp(self.fisher_vp(jv), transpose=True).mean(0)


class _AutogradFisher:
    """Per-task Hessian of the KL at theta'_old by autograd, for policies ``MLPDerivatives`` cannot take.

    For KL(N(mu_old, s_old) || N(mu(theta'), s)) at mu = mu_old, s = s_old it is exactly
    E_s[J_mu^T diag(s^-2) J_mu] on the network's parameters, and 2 I on the log-stds (no cross
    terms), per unit of step weight: one forward-mode product J_mu u and one backward J_mu^T y on kept
    graphs.
    """

    def __init__(
        self, policy: MAMLPolicy, adapted: th.Tensor, obs: th.Tensor, weight: th.Tensor, log_std: th.Tensor
    ) -> None:
        self.log_std = policy.log_std_slice
        with th.enable_grad():
            self.leaf = adapted.detach().requires_grad_()
            self.mean, _ = policy.mean_log_std(self.leaf, obs)
            # J_mu^T w as a differentiable function of a dummy w: its backward gives J_mu u (the
            # "double-vjp" forward-mode product), reusing this graph (twice as fast as torch.func.jvp).
            self.dummy = th.zeros_like(self.mean, requires_grad=True)
            (self.vjp,) = th.autograd.grad(self.mean, self.leaf, grad_outputs=self.dummy, create_graph=True)
        self.weight = weight.unsqueeze(-1) * th.exp(-2 * log_std).unsqueeze(-2)
        self.weight_sum = weight.sum(1, keepdim=True)  # 1 per task (0 for a task without steps)

    def __call__(self, vectors: th.Tensor) -> th.Tensor:
        (jmu,) = th.autograd.grad(self.vjp, self.dummy, grad_outputs=vectors, retain_graph=True)
        (fv,) = th.autograd.grad(self.mean, self.leaf, grad_outputs=jmu * self.weight, retain_graph=True)
        fv[:, self.log_std] += 2.0 * self.weight_sum * vectors[:, self.log_std]
        return fv
