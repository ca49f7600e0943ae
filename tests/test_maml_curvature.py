"""The closed-form derivatives of ``sb3_maml.common.derivatives.closed_form`` against plain autograd and
against the autograd engine on the same policy (the autograd path is itself checked against finite differences
in test_maml_math.py, as is the default, closed-form, path there)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from objective_from_batches import objective_from_batches
from torch import nn

import sb3_maml.common.derivatives.closed_form as curvature
from sb3_maml.common.batch import Batch
from sb3_maml.common.derivatives import derivatives_for
from sb3_maml.common.derivatives.closed_form import MLPDerivatives
from sb3_maml.common.inner_loop import InnerLoop
from sb3_maml.common.losses import StepLoss, inner_loss
from sb3_maml.common.policies import MAMLPolicy, gaussian_log_prob

OBS_DIM, ACT_DIM, N_TASKS, N = 4, 2, 3, 30


def policy_with(activation: type[nn.Module], seed: int = 0, context_size: int = 0) -> MAMLPolicy:
    """A small float64 policy; with ``context_size``, CAVIA's context (set away from 0, as after a step)."""
    th.manual_seed(seed)
    policy = MAMLPolicy(
        spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
        spaces.Box(-1, 1, (ACT_DIM,), np.float32),
        lambda _: 1e-3,
        net_arch=dict(pi=[7, 5], vf=[]),
        activation_fn=activation,
        log_std_init=-0.4,
        context_size=context_size,
    ).double()
    if context_size:
        with th.no_grad():
            policy.features_extractor.context.copy_(th.linspace(-0.5, 0.7, context_size))
    return policy


# Without and with CAVIA's context joined to the input (its own op in the closed form).
CONTEXT_SIZES = pytest.mark.parametrize("context_size", [0, 3], ids=["no-context", "context"])


def random_batch(seed: int) -> Batch:
    g = th.Generator().manual_seed(seed)
    mask = (th.rand(N_TASKS, N, generator=g, dtype=th.float64) > 0.25).double()
    mask[-1, N // 2 :] = 0  # a task with fewer steps, as packing leaves it
    return Batch(
        obs=th.randn(N_TASKS, N, OBS_DIM, generator=g, dtype=th.float64),
        actions=th.randn(N_TASKS, N, ACT_DIM, generator=g, dtype=th.float64),
        advantages=th.randn(N_TASKS, N, generator=g, dtype=th.float64) * mask,
        mask=mask,
    )


def perturbed_params(policy: MAMLPolicy) -> th.Tensor:
    """Per-task parameters away from each other (as after an inner step), [M, P]."""
    theta = policy.get_flat_actor_params()
    g = th.Generator().manual_seed(3)
    return theta + 0.1 * th.randn(N_TASKS, theta.numel(), generator=g, dtype=th.float64)


ACTIVATIONS = [nn.ReLU, nn.Tanh, nn.Identity]


def log_prob(policy: MAMLPolicy, params: th.Tensor, batch: Batch) -> th.Tensor:
    mean, log_std = policy.mean_log_std(params, batch.obs)
    return gaussian_log_prob(mean, log_std, batch.actions)


def reference_inner_gradient(policy, params, batch, kind, old) -> tuple[th.Tensor, th.Tensor]:
    """Plain autograd: the per-task inner-loss gradient with its graph, and the leaf it is taken at."""
    leaf = params.clone().requires_grad_()
    loss = inner_loss(log_prob(policy, leaf, batch), old, batch.advantages, batch.mask, kind).sum()
    return th.autograd.grad(loss, leaf, create_graph=True)[0], leaf


def make_objective(policy, theta, kind, first_order, inner, valid, closed_form=None, **kwargs):
    loop = InnerLoop(derivatives_for(policy, closed_form), 0.3, kind)
    return objective_from_batches(loop, theta, inner, valid, first_order, **kwargs)


@pytest.fixture(params=[False, True], ids=["one-chunk", "task-per-chunk"])
def chunking(request, monkeypatch):
    if request.param:  # every task its own chunk: the per-chunk bookkeeping must agree too
        monkeypatch.setattr(curvature, "CHUNK_ROWS", 1)


@CONTEXT_SIZES
@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("kind", ["lvc", "reinforce"])
def test_inner_gradient_and_hvp_match_autograd(activation, kind, chunking, context_size):
    policy = policy_with(activation, context_size=context_size)
    derivatives = MLPDerivatives.for_policy(policy)
    assert derivatives is not None
    params, batch = perturbed_params(policy), random_batch(1)
    old = log_prob(policy, params, batch).detach() + 0.05  # ratio != 1: the general LVC Hessian
    reference, leaf = reference_inner_gradient(policy, params, batch, kind, old)
    loss = StepLoss(kind, batch.advantages, batch.mask, old)
    closed = derivatives.gradient(params, batch, loss, keep=True)
    auto = derivatives_for(policy, closed_form=False).gradient(params, batch, loss, keep=True)
    v = th.randn(params.shape, generator=th.Generator().manual_seed(4), dtype=th.float64)
    (hv_reference,) = th.autograd.grad(reference, leaf, grad_outputs=v)
    for result in (closed, auto):  # both engines of the one interface
        th.testing.assert_close(result.grad, reference.detach(), rtol=1e-10, atol=1e-12)
        th.testing.assert_close(result.log_prob, log_prob(policy, params, batch).detach())
        th.testing.assert_close(result.curvature(v), hv_reference, rtol=1e-9, atol=1e-11)


@CONTEXT_SIZES
@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_fisher_vp_is_the_kl_hessian(activation, chunking, context_size):
    policy = policy_with(activation, context_size=context_size)
    derivatives = MLPDerivatives.for_policy(policy)
    params, batch = perturbed_params(policy), random_batch(2)
    weight = batch.mask / batch.mask.sum(1, keepdim=True)
    v = th.randn(params.shape, generator=th.Generator().manual_seed(5), dtype=th.float64)
    with th.no_grad():
        old_mean, old_log_std = policy.mean_log_std(params, batch.obs)

    def weighted_kl(p: th.Tensor) -> th.Tensor:
        from sb3_maml.common.policies import gaussian_kl

        mean, log_std = policy.mean_log_std(p, batch.obs)
        return (gaussian_kl(old_mean, old_log_std, mean, log_std) * weight).sum()

    leaf = params.clone().requires_grad_()
    (grad,) = th.autograd.grad(weighted_kl(leaf), leaf, create_graph=True)
    (reference,) = th.autograd.grad(grad, leaf, grad_outputs=v)
    for engine in (derivatives, derivatives_for(policy, closed_form=False)):
        fisher = engine.fisher(params, batch.obs, weight)
        th.testing.assert_close(fisher(v), reference, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize(
    ("kind", "n_steps", "first_order"),
    [("lvc", 1, False), ("lvc", 2, False), ("reinforce", 1, False), ("lvc", 2, True)],
)
@CONTEXT_SIZES
def test_meta_objective_is_the_same_either_way(
    activation, kind, n_steps, first_order, chunking, context_size
):
    policy = policy_with(activation, context_size=context_size)
    theta = policy.get_flat_actor_params()
    objectives = []
    for closed_form in (True, False):
        inner = [random_batch(10 + k) for k in range(n_steps)]
        objective = make_objective(policy, theta, kind, first_order, inner, random_batch(99), closed_form)
        assert objective.engine.closed_form is closed_form
        objectives.append(objective)
    closed, auto = objectives
    v = th.randn(theta.shape, generator=th.Generator().manual_seed(6), dtype=th.float64)
    th.testing.assert_close(closed.adapted_params, auto.adapted_params, rtol=1e-12, atol=1e-12)
    assert closed.loss_old == pytest.approx(auto.loss_old, rel=1e-12)
    loss_at_old, kl_at_old = closed.loss_and_kl(theta)  # theta_old: the sampling policies themselves
    assert loss_at_old == pytest.approx(closed.loss_old, rel=1e-12) and kl_at_old == pytest.approx(
        0, abs=1e-14
    )
    th.testing.assert_close(closed.gradient(), auto.gradient(), rtol=1e-9, atol=1e-12)
    th.testing.assert_close(closed.kl_hvp(v), auto.kl_hvp(v), rtol=1e-9, atol=1e-12)
    for a, b in zip(closed.loss_and_kl(theta + 1e-2 * v), auto.loss_and_kl(theta + 1e-2 * v), strict=True):
        assert a == pytest.approx(b, rel=1e-10, abs=1e-14)


def test_other_activations_fall_back_to_autograd():
    policy = policy_with(nn.ELU)
    assert MLPDerivatives.for_policy(policy) is None
    assert not derivatives_for(policy).closed_form
    with pytest.raises(ValueError, match="closed-form derivatives need"):
        derivatives_for(policy, closed_form=True)


@pytest.mark.parametrize("activation", [nn.ReLU, nn.Tanh])
def test_bfloat16_products_are_close_to_the_exact_ones(activation):
    policy = policy_with(activation)
    theta = policy.get_flat_actor_params()
    objectives = []
    for dtype in (None, th.bfloat16):
        inner = [random_batch(10)]
        objectives.append(
            make_objective(policy, theta, "lvc", False, inner, random_batch(99), curvature_dtype=dtype)
        )
    exact, low = objectives
    assert th.equal(low.gradient(), exact.gradient())  # only the products change precision
    for seed in range(3):
        v = th.randn(theta.shape, generator=th.Generator().manual_seed(seed), dtype=th.float64)
        hv, hv_low = exact.kl_hvp(v), low.kl_hvp(v)
        assert hv_low.dtype == th.float64
        error = float(th.linalg.norm(hv_low - hv) / th.linalg.norm(hv))
        assert 1e-5 < error < 2e-2  # bfloat16 rounding (8-bit mantissa), not exact, not wrong


def test_curvature_dtype_needs_the_closed_form_path():
    policy = policy_with(nn.ELU)
    with pytest.raises(ValueError, match="curvature dtype needs"):
        theta, batches = policy.get_flat_actor_params(), [random_batch(1)]
        make_objective(policy, theta, "lvc", False, batches, random_batch(2), curvature_dtype=th.bfloat16)


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("kind", ["lvc", "reinforce"])
def test_line_search_at_theta_old_is_exactly_the_sampling_policy_in_float32(activation, kind):
    # The pass's log-probabilities round differently from gaussian_log_prob (~1e-7 in float32): the
    # surrogate's constants must come from the line search's own formula, so that at theta_old the
    # ratio is exactly 1 (else a step that does not improve can pass "loss < loss_old").
    policy = policy_with(activation).float()
    theta = policy.get_flat_actor_params()

    def single(batch: Batch) -> Batch:
        return Batch(*(x.float() for x in (batch.obs, batch.actions, batch.advantages, batch.mask)))

    inner = [single(random_batch(10 + k)) for k in range(2)]
    objective = make_objective(policy, theta, kind, False, inner, single(random_batch(99)))
    assert objective.engine.closed_form
    assert objective.loss_and_kl(theta) == (objective.loss_old, 0.0)


def test_a_bfloat16_copy_keeps_one_tensor_for_a_relu_slope_and_the_next_input():
    policy = policy_with(nn.ReLU)
    derivatives = MLPDerivatives.for_policy(policy)
    params, batch = perturbed_params(policy), random_batch(1)
    old = log_prob(policy, params, batch).detach()
    kept = derivatives.gradient(params, batch, StepLoss("lvc", batch.advantages, batch.mask, old), keep=True)
    kept = kept.curvature.linearizations
    low = kept[0].to(th.bfloat16)
    relus = [j for j, op in enumerate(derivatives.ops) if op.kind == "relu"]
    assert relus and all(kept[0].slopes[j] is kept[0].inputs[j + 1] for j in relus)
    assert all(low.slopes[j] is low.inputs[j + 1] and low.inputs[j + 1].dtype == th.bfloat16 for j in relus)
