"""The closed-form derivatives of ``sb3_maml.curvature`` against autograd on the same policy (the
autograd path is itself checked against finite differences in test_maml_math.py, as is the default,
closed-form, path there)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

import sb3_maml.curvature as curvature
from sb3_maml.curvature import MLPDerivatives
from sb3_maml.meta_objective import MetaObjective, inner_step, log_prob
from sb3_maml.policies import MAMLPolicy
from sb3_maml.returns import Batch

OBS_DIM, ACT_DIM, N_TASKS, N = 4, 2, 3, 30


def policy_with(activation: type[nn.Module], seed: int = 0) -> MAMLPolicy:
    th.manual_seed(seed)
    policy = MAMLPolicy(
        spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
        spaces.Box(-1, 1, (ACT_DIM,), np.float32),
        lambda _: 1e-3,
        net_arch=dict(pi=[7, 5], vf=[]),
        activation_fn=activation,
        log_std_init=-0.4,
    )
    return policy.double()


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


@pytest.fixture(params=[False, True], ids=["one-chunk", "task-per-chunk"])
def chunking(request, monkeypatch):
    if request.param:  # every task its own chunk: the per-chunk bookkeeping must agree too
        monkeypatch.setattr(curvature, "_CHUNK_ROWS", 1)


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("kind", ["lvc", "reinforce"])
def test_inner_gradient_and_hvp_match_autograd(activation, kind, chunking):
    policy = policy_with(activation)
    derivatives = MLPDerivatives.for_policy(policy)
    assert derivatives is not None
    params, batch = perturbed_params(policy), random_batch(1)
    old = log_prob(policy, params, batch).detach() + 0.05  # ratio != 1: the general LVC Hessian
    leaf = params.clone().requires_grad_()
    _, reference = inner_step(policy, leaf, batch, 1.0, kind, old, create_graph=True)
    objective = MetaObjective(policy, params[0], 0.1, kind, False)
    grad, kept = derivatives.gradient(
        params, batch.obs, batch.actions, objective._inner_derivatives(batch, old), keep=True
    )
    th.testing.assert_close(grad, reference.detach(), rtol=1e-10, atol=1e-12)
    v = th.randn(params.shape, generator=th.Generator().manual_seed(4), dtype=th.float64)
    (hv_reference,) = th.autograd.grad(reference, leaf, grad_outputs=v)
    th.testing.assert_close(derivatives.hvp(kept, v), hv_reference, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_fisher_vp_is_the_kl_hessian(activation, chunking):
    policy = policy_with(activation)
    derivatives = MLPDerivatives.for_policy(policy)
    params, batch = perturbed_params(policy), random_batch(2)
    weight = batch.mask / batch.mask.sum(1, keepdim=True)
    v = th.randn(params.shape, generator=th.Generator().manual_seed(5), dtype=th.float64)
    with th.no_grad():
        old_mean, old_log_std = policy.mean_log_std(params, batch.obs)

    def weighted_kl(p: th.Tensor) -> th.Tensor:
        from sb3_maml.policies import gaussian_kl

        mean, log_std = policy.mean_log_std(p, batch.obs)
        return (gaussian_kl(old_mean, old_log_std, mean, log_std) * weight).sum()

    leaf = params.clone().requires_grad_()
    (grad,) = th.autograd.grad(weighted_kl(leaf), leaf, create_graph=True)
    (reference,) = th.autograd.grad(grad, leaf, grad_outputs=v)
    fisher = derivatives.fisher(params, batch.obs, weight)
    th.testing.assert_close(derivatives.fisher_vp(fisher, v), reference, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize(
    ("kind", "n_steps", "first_order"),
    [("lvc", 1, False), ("lvc", 2, False), ("reinforce", 1, False), ("lvc", 2, True)],
)
def test_meta_objective_is_the_same_either_way(activation, kind, n_steps, first_order, chunking):
    policy = policy_with(activation)
    theta = policy.get_flat_actor_params()
    objectives = []
    for analytic in (True, False):
        objective = MetaObjective(policy, theta, 0.3, kind, first_order, analytic=analytic)
        assert objective.analytic is analytic
        for k in range(n_steps):
            objective.add_inner_batch(random_batch(10 + k))
        objective.set_valid_batch(random_batch(99))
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
    theta = policy.get_flat_actor_params()
    assert not MetaObjective(policy, theta, 0.1, "lvc", False).analytic
    with pytest.raises(ValueError, match="analytic derivatives need"):
        MetaObjective(policy, theta, 0.1, "lvc", False, analytic=True)


@pytest.mark.parametrize("activation", [nn.ReLU, nn.Tanh])
def test_bfloat16_products_are_close_to_the_exact_ones(activation):
    policy = policy_with(activation)
    theta = policy.get_flat_actor_params()
    objectives = []
    for dtype in (None, th.bfloat16):
        objective = MetaObjective(policy, theta, 0.3, "lvc", False, curvature_dtype=dtype)
        objective.add_inner_batch(random_batch(10))
        objective.set_valid_batch(random_batch(99))
        objectives.append(objective)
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
    with pytest.raises(ValueError, match="curvature_dtype needs"):
        MetaObjective(policy, policy.get_flat_actor_params(), 0.1, "lvc", False, curvature_dtype=th.bfloat16)


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("kind", ["lvc", "reinforce"])
def test_line_search_at_theta_old_is_exactly_the_sampling_policy_in_float32(activation, kind):
    # The pass's log-probabilities round differently from gaussian_log_prob (~1e-7 in float32): the
    # surrogate's constants must come from the line search's own formula, so that at theta_old the
    # ratio is exactly 1 (else a step that does not improve can pass "loss < loss_old").
    policy = policy_with(activation).float()
    theta = policy.get_flat_actor_params()
    objective = MetaObjective(policy, theta, 0.3, kind, False)
    assert objective.analytic

    def single(batch: Batch) -> Batch:
        return Batch(*(x.float() for x in (batch.obs, batch.actions, batch.advantages, batch.mask)))

    for k in range(2):
        objective.add_inner_batch(single(random_batch(10 + k)))
    objective.set_valid_batch(single(random_batch(99)))
    assert objective.loss_and_kl(theta) == (objective.loss_old, 0.0)


def test_a_bfloat16_copy_keeps_one_tensor_for_a_relu_slope_and_the_next_input():
    policy = policy_with(nn.ReLU)
    derivatives = MLPDerivatives.for_policy(policy)
    params, batch = perturbed_params(policy), random_batch(1)
    old = log_prob(policy, params, batch).detach()
    objective = MetaObjective(policy, params[0], 0.1, "lvc", False)
    _, kept = derivatives.gradient(
        params, batch.obs, batch.actions, objective._inner_derivatives(batch, old), keep=True
    )
    low = kept[0].to(th.bfloat16)
    relus = [j for j, op in enumerate(derivatives.ops) if op.kind == "relu"]
    assert relus and all(kept[0].slopes[j] is kept[0].inputs[j + 1] for j in relus)
    assert all(low.slopes[j] is low.inputs[j + 1] and low.inputs[j + 1].dtype == th.bfloat16 for j in relus)
