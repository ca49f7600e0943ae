"""ProMP's objective against independent references: its value against a direct computation (the adaptation
written out by autograd, PPO's clipped surrogate and the inner KL penalty written out), its gradient
against autograd of that computation and against central finite differences (1 and 2 inner steps, both
derivative engines), and its first gradient against MAML's meta-gradient on the same batches."""

from __future__ import annotations

import pytest
import torch as th
from objective_from_batches import objective_from_batches
from test_maml_math import ALPHA, N_TASKS, central_difference, log_prob, random_batch, small_policy

from sb3_maml.common.derivatives import derivatives_for
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.losses import StepLoss, inner_loss
from sb3_maml.common.policies import MAMLPolicy, gaussian_kl
from sb3_maml.promp.objective import ProMPObjective

CLIP = 0.2


def promp_objective(
    policy: MAMLPolicy,
    n_steps: int,
    closed_form: bool | None = None,
    coef: float = 0.7,
    seed: int = 0,
    keep_curvature: bool = False,
) -> ProMPObjective:
    """ProMP's objective on random batches; ``keep_curvature``: the steps keep theirs, as in training, so
    the objective reuses them at theta_old."""
    loop = InnerLoop(derivatives_for(policy, closed_form), ALPHA, "lvc")
    theta = policy.get_flat_actor_params()
    steps: list[InnerStep] = []
    params = theta
    for k in range(n_steps):
        steps.append(loop.step(params, random_batch(seed + 10 + k), keep_curvature=keep_curvature))
        params = steps[-1].adapted
    return ProMPObjective(
        loop, policy, theta, steps, random_batch(seed + 99), CLIP, [coef * (k + 1) for k in range(n_steps)]
    )


def direct_loss(policy: MAMLPolicy, objective: ProMPObjective, theta: th.Tensor) -> th.Tensor:
    """The objective written out: adaptation by autograd (create_graph), the clipped surrogate as
    min(r A, clip(r) A), the penalty as the masked state-mean Gaussian KL to each batch's sampler."""
    params = theta.expand(N_TASKS, -1)
    penalties = []
    for k, step in enumerate(objective.steps):
        batch = step.batch
        with th.no_grad():
            old_mean, old_log_std = policy.mean_log_std(step.params, batch.obs)
        mean, log_std = policy.mean_log_std(params, batch.obs)
        kl = (gaussian_kl(old_mean, old_log_std, mean, log_std) * batch.mask).sum(1) / batch.mask.sum(1)
        penalties.append(objective.inner_kl_coef[k] * kl.mean())
        lp = log_prob(policy, params, batch)
        loss = inner_loss(lp, step.old_log_prob, batch.advantages, batch.mask, "lvc").sum()
        (grad,) = th.autograd.grad(loss, params, create_graph=True)
        params = params - ALPHA * grad
    v = objective.valid_batch
    with th.no_grad():
        old = log_prob(policy, objective.steps[-1].adapted, v)
    ratio = th.exp(log_prob(policy, params, v) - old)
    clipped = th.minimum(ratio * v.advantages, ratio.clamp(1 - CLIP, 1 + CLIP) * v.advantages)
    surrogate = -((clipped * v.mask).sum(1) / v.mask.sum(1)).mean()
    return surrogate + th.stack(penalties).mean()


def displaced(theta: th.Tensor, scale: float = 0.25) -> th.Tensor:
    g = th.Generator().manual_seed(3)
    return theta + scale * th.randn(theta.shape, generator=g, dtype=th.float64)


@pytest.mark.parametrize(("n_steps", "closed_form"), [(1, None), (2, None), (1, False), (2, False)])
def test_value_and_gradient_match_the_direct_computation_and_finite_differences(n_steps, closed_form):
    policy = small_policy()
    objective = promp_objective(policy, n_steps, closed_form)
    theta = displaced(objective.theta_old)
    result = objective.evaluate(theta)
    assert 0 < result.clip_fraction < 1  # away from theta_old: some ratios are clipped, some are not
    assert all(kl > 0 for kl in result.inner_kls)
    point = theta.clone().requires_grad_()
    reference = direct_loss(policy, objective, point)
    assert result.loss == pytest.approx(reference.item(), rel=1e-10, abs=1e-12)
    (autograd,) = th.autograd.grad(reference, point)
    th.testing.assert_close(result.gradient, autograd, rtol=1e-7, atol=1e-10)
    assert_gradient_matches_finite_differences(objective, theta, result.gradient)


def assert_gradient_matches_finite_differences(
    objective: ProMPObjective, point: th.Tensor, gradient: th.Tensor
) -> None:
    """The gradient along 3 random directions against central differences of the objective's value."""
    g = th.Generator().manual_seed(5)
    for _ in range(3):
        direction = th.randn(point.shape, generator=g, dtype=th.float64)
        fd = central_difference(
            lambda x: th.tensor(objective.evaluate(x, need_gradient=False).loss, dtype=th.float64),
            point,
            direction,
            1e-6,
        )
        assert float(gradient @ direction) == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


def test_the_clipped_surrogate_is_the_lvc_surrogate_inside_the_clip_range_and_flat_outside():
    g = th.Generator().manual_seed(0)
    adv, mask = th.randn(2, 50, generator=g, dtype=th.float64), th.ones(2, 50, dtype=th.float64)
    old = th.zeros(2, 50, dtype=th.float64)
    near = 0.05 * th.randn(2, 50, generator=g, dtype=th.float64)  # |log r| < log(1.2): never clipped
    near = near.clamp(-0.15, 0.15)
    clip, lvc = StepLoss("clip", adv, mask, old, clip_range=CLIP), StepLoss("lvc", adv, mask, old)
    th.testing.assert_close(clip.per_task(near), lvc.per_task(near))
    far = th.full((2, 50), 1.0, dtype=th.float64)  # r = e > 1.2: clipped where A > 0, kept where A < 0
    expected = -th.where(adv > 0, (1 + CLIP) * adv, far.exp() * adv).mean(1)
    th.testing.assert_close(clip.per_task(far), expected)
    with pytest.raises(ValueError, match="clip_range"):
        StepLoss("clip", adv, mask, old)


@pytest.mark.parametrize("n_steps", [1, 2])
@pytest.mark.parametrize("keep_curvature", [False, True])
def test_the_first_gradient_is_mamls_meta_gradient_on_the_same_batches(n_steps, keep_curvature):
    policy = small_policy(seed=1)
    objective = promp_objective(policy, n_steps, coef=5.0, seed=1, keep_curvature=keep_curvature)
    first = objective.evaluate(objective.theta_old)  # kept curvature: the iteration's steps reused
    assert first.clip_fraction == 0 and first.inner_kls == pytest.approx([0.0] * n_steps, abs=1e-12)
    loop = objective.inner_loop
    maml = objective_from_batches(
        loop, objective.theta_old, [step.batch for step in objective.steps], objective.valid_batch
    )
    th.testing.assert_close(first.gradient, maml.gradient(), rtol=1e-10, atol=1e-12)


def test_one_coefficient_per_inner_step_is_required():
    policy = small_policy()
    objective = promp_objective(policy, 2)
    with pytest.raises(ValueError, match="one entry per inner step"):
        ProMPObjective(
            objective.inner_loop,
            policy,
            objective.theta_old,
            objective.steps,
            objective.valid_batch,
            CLIP,
            [0.1],
        )
