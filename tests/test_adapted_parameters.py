"""Which parameters adapt (``MetaAlgorithm(adapted_params=...)``): ANIL's head and CAVIA's context.

The maths: the meta-gradient and the KL-Hessian products of MAML, and ProMP's objective, through a
head-only or context-only inner step, against central finite differences and across the two derivative
engines (1 and 2 inner steps). The models: an inner step moves only what adapts, CAVIA's meta-policy keeps
its context at 0, Meta-SGD's step sizes learn only where they act, a zip remembers what it adapts, and bad
values are named. The SB3 behaviour (exact resume, seeding) runs in tests/test_sb3_behaviour.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from objective_from_batches import objective_from_batches
from test_maml_math import (
    ACT_DIM,
    ALPHA,
    N_TASKS,
    OBS_DIM,
    central_difference,
    kl_hessian_by_finite_differences,
    random_batch,
)
from test_promp_math import assert_gradient_matches_finite_differences
from torch import nn

from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML, META_ALGORITHMS, ProMP
from sb3_maml.common.context import CONTEXT
from sb3_maml.common.derivatives import derivatives_for
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.policies import HEAD, MAMLPolicy
from sb3_maml.promp.objective import ProMPObjective

CONTEXT_SIZE = 3
ADAPTS = ["head", "context"]
TINY = dict(meta_batch_size=2, fast_batch_size=2, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))


def policy_and_step_sizes(adapt: str, activation: type[nn.Module] = nn.Tanh) -> tuple[MAMLPolicy, th.Tensor]:
    """A float64 policy, tanh by default (smooth: finite differences exact to O(eps^2)), with CAVIA's
    context for ``adapt="context"``, and the inner step sizes that adapt only the head or only the context."""
    th.manual_seed(0)
    policy = MAMLPolicy(
        spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
        spaces.Box(-1, 1, (ACT_DIM,), np.float32),
        lambda _: 1e-3,
        net_arch=dict(pi=[6, 6], vf=[]),
        activation_fn=activation,
        log_std_init=-0.3,
        context_size=CONTEXT_SIZE if adapt == "context" else 0,
    ).double()
    mask = policy.actor_mask(HEAD if adapt == "head" else (CONTEXT,)).double()
    return policy, ALPHA * mask


def maml_objective(adapt: str, n_steps: int, closed_form: bool):
    policy, alpha = policy_and_step_sizes(adapt)
    loop = InnerLoop(derivatives_for(policy, closed_form), alpha, "lvc")
    theta = policy.get_flat_actor_params()
    inner = [random_batch(10 + k) for k in range(n_steps)]
    return policy, theta, alpha, objective_from_batches(loop, theta, inner, random_batch(99))


@pytest.mark.parametrize("n_steps", [1, 2])
@pytest.mark.parametrize("adapt", ADAPTS)
def test_maml_derivatives_through_a_partial_inner_step_match_finite_differences(adapt, n_steps):
    policy, theta, alpha, closed = maml_objective(adapt, n_steps, closed_form=True)
    *_, auto = maml_objective(adapt, n_steps, closed_form=False)
    assert closed.engine.closed_form and not auto.engine.closed_form
    moved = (closed.adapted_params - theta).abs()
    assert bool((moved[:, alpha == 0] == 0).all()) and bool((moved[:, alpha > 0] > 0).any())
    g = th.Generator().manual_seed(2)
    v = th.randn(theta.shape, generator=g, dtype=th.float64)
    fd = central_difference(lambda p: closed.loss_and_kl(p)[0], theta, v, eps=1e-6)
    assert float(closed.gradient() @ v) == pytest.approx(float(fd), rel=1e-6)
    fd_hvp = kl_hessian_by_finite_differences(policy, closed, theta, v)
    assert th.linalg.norm(closed.kl_hvp(v) - fd_hvp) / th.linalg.norm(fd_hvp) < 1e-4
    th.testing.assert_close(closed.gradient(), auto.gradient(), rtol=1e-9, atol=1e-12)
    th.testing.assert_close(closed.kl_hvp(v), auto.kl_hvp(v), rtol=1e-9, atol=1e-12)
    # The partial step is not MAML's: adapting everything gives another meta-gradient.
    full = InnerLoop(closed.engine, ALPHA, "lvc")
    everything = objective_from_batches(
        full, theta, [random_batch(10 + k) for k in range(n_steps)], random_batch(99)
    )
    assert not th.allclose(everything.gradient(), closed.gradient(), rtol=1e-3)


@pytest.mark.parametrize("n_steps", [1, 2])
@pytest.mark.parametrize("adapt", ADAPTS)
def test_promps_gradient_through_a_partial_inner_step_matches_finite_differences(adapt, n_steps):
    objectives = []
    for closed_form in (True, False):
        policy, alpha = policy_and_step_sizes(adapt)
        loop = InnerLoop(derivatives_for(policy, closed_form), alpha, "lvc")
        theta = policy.get_flat_actor_params()
        steps: list[InnerStep] = []
        params = theta
        for k in range(n_steps):
            steps.append(loop.step(params, random_batch(10 + k)))
            params = steps[-1].adapted
        coefs = [0.7 * (k + 1) for k in range(n_steps)]
        objectives.append(ProMPObjective(loop, policy, theta, steps, random_batch(99), 0.2, coefs))
    closed, auto = objectives
    point = theta + 0.25 * th.randn(theta.shape, generator=th.Generator().manual_seed(3), dtype=th.float64)
    result = closed.evaluate(point)
    th.testing.assert_close(result.gradient, auto.evaluate(point).gradient, rtol=1e-9, atol=1e-12)
    assert_gradient_matches_finite_differences(closed, point, result.gradient)


class CountingProducts:
    """Counts the batched matrix products the closed form calls (``th.bmm`` / ``th.baddbmm``)."""

    def __init__(self, monkeypatch) -> None:
        self.calls = 0
        for name in ("bmm", "baddbmm"):
            original = getattr(th, name)

            def counted(*args, _original=original, **kwargs):
                self.calls += 1
                return _original(*args, **kwargs)

            monkeypatch.setattr(th, name, counted)

    def run(self, fn):
        """(fn(), the products it called)."""
        before = self.calls
        result = fn()
        return result, self.calls - before


@pytest.mark.parametrize("activation", [nn.Tanh, nn.ReLU])
@pytest.mark.parametrize("adapt", ADAPTS)
def test_the_closed_form_restricted_to_the_adapted_block_equals_the_full_one_and_skips_work(
    adapt, activation, monkeypatch
):
    policy, alpha = policy_and_step_sizes(adapt, activation)  # ReLU: the paper's policy
    block = alpha != 0
    batch = random_batch(5)
    v = th.randn(N_TASKS, block.numel(), generator=th.Generator().manual_seed(4), dtype=th.float64)
    engine, reference = derivatives_for(policy, True), derivatives_for(policy, False)
    assert engine.closed_form and not reference.closed_form
    loss = InnerLoop(engine, ALPHA, "lvc").loss(batch)
    params = policy.get_flat_actor_params().expand(N_TASKS, -1)
    count = CountingProducts(monkeypatch)
    grad, n_full = count.run(lambda: engine.gradient(params, batch, loss).grad)
    grad_block, n_block = count.run(lambda: engine.gradient(params, batch, loss, outputs=block).grad)
    th.testing.assert_close(grad_block, grad * block, rtol=1e-12, atol=0)
    assert n_block < n_full
    curvature = engine.gradient(params, batch, loss, keep=True).curvature
    exact = reference.gradient(params, batch, loss, keep=True).curvature
    hv, n_full = count.run(lambda: curvature(v))
    th.testing.assert_close(hv, exact(v), rtol=1e-9, atol=1e-12)
    # into the block (the step's Jacobian): the block's entries of H v, the rest not computed
    hv_into, n_into = count.run(lambda: curvature(v, block))
    th.testing.assert_close(hv_into, hv * block, rtol=1e-12, atol=0)
    th.testing.assert_close(hv_into, exact(v, block), rtol=1e-9, atol=1e-12)
    # from the block (its transpose): every entry of H v for v on the block, its zero groups skipped
    hv_from, n_from = count.run(lambda: curvature(v * block))
    th.testing.assert_close(hv_from, exact(v * block), rtol=1e-9, atol=1e-12)
    assert n_into < n_full and n_from < n_full


def tiny(algo: str, **kwargs) -> MAML | ProMP:
    return META_ALGORITHMS[algo]("MlpPolicy", Navigation2DVecEnv(4), seed=0, **{**TINY, **kwargs})


def adapt_kwargs(adapt: str) -> dict:
    return dict(adapted_params=adapt, context_size=2 if adapt == "context" else 0)


@pytest.mark.parametrize("adapt", ADAPTS)
@pytest.mark.parametrize("algo", list(META_ALGORITHMS))
def test_training_and_adapt_move_only_what_they_should(algo, adapt, tmp_path):
    model = tiny(algo, **adapt_kwargs(adapt))
    mask = model.policy.actor_mask(HEAD if adapt == "head" else (CONTEXT,)).bool()
    before = model.policy.get_flat_actor_params()
    model.learn(n_meta_iterations=2)
    theta = model.policy.get_flat_actor_params()
    assert bool((theta[~mask] != before[~mask]).any())  # the outer step moves the network
    if adapt == "context":
        assert bool((theta[mask] == 0).all())  # CAVIA: the meta-policy's context stays 0
    task = model.get_env().env_method("sample_tasks", 1, indices=[0])[0][0]
    adapted = model.adapt(task).params
    assert bool((adapted[~mask] == theta[~mask]).all()) and bool((adapted[mask] != theta[mask]).any())
    model.save(tmp_path / "model.zip")
    loaded = type(model).load(tmp_path / "model.zip", env=Navigation2DVecEnv(4))
    assert (loaded.adapted_params, loaded.context_size) == (model.adapted_params, model.context_size)
    th.testing.assert_close(loaded.policy.get_flat_actor_params(), theta, rtol=0, atol=0)
    th.testing.assert_close(loaded.inner_loop().fast_lr, model.inner_loop().fast_lr)


def test_meta_sgd_learns_the_step_sizes_of_the_head_only():
    model = tiny("maml", adapted_params="head", learn_fast_lr=True)
    mask = model.policy.actor_mask(HEAD).bool()
    start = model.policy.log_fast_lr.detach().clone()
    model.learn(n_meta_iterations=2)
    log_fast_lr = model.policy.log_fast_lr.detach()
    assert bool((log_fast_lr[~mask] == start[~mask]).all()) and bool((log_fast_lr[mask] != start[mask]).any())
    assert bool((model.inner_loop().fast_lr[~mask] == 0).all())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(adapted_params="context"), "needs context_size >= 1"),
        (dict(adapted_params="all", context_size=2), "needs adapted_params='context'"),
        (dict(adapted_params="head", context_size=2), "needs adapted_params='context'"),
        (dict(adapted_params="context", context_size=-1), "context_size must be an integer >= 0"),
        (dict(adapted_params="context", context_size=1.5), "context_size must be an integer >= 0"),
        (dict(adapted_params="weights"), "adapted_params must be one of"),
        (
            dict(adapted_params="context", context_size=2, policy_kwargs=dict(context_size=2)),
            "not in policy_kwargs",
        ),
        (
            dict(
                adapted_params="context", context_size=2, policy_kwargs=dict(share_features_extractor=False)
            ),
            "share_features_extractor",
        ),
    ],
)
@pytest.mark.parametrize("algo", list(META_ALGORITHMS))
def test_bad_values_are_named(algo, kwargs, match):
    with pytest.raises(ValueError, match=match):
        tiny(algo, **kwargs)


def test_a_head_the_policy_lacks_is_named():
    class Headless(MAMLPolicy):
        def actor_mask(self, prefixes):  # a policy whose layout has no parameter of that name
            return th.zeros_like(super().actor_mask(prefixes))

    with pytest.raises(ValueError, match="has no actor parameters named action_net"):
        MAML(Headless, Navigation2DVecEnv(4), adapted_params="head", **TINY)
