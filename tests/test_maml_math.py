"""The math of sb3_maml against independent references: finite differences, dense Hessians, a direct
linear solve, and the closed-form Hessian of a Gaussian bandit's expected return."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from objective_from_batches import objective_from_batches
from torch import nn

from sb3_maml.common.batch import Batch, process_episodes
from sb3_maml.common.derivatives import derivatives_for
from sb3_maml.common.inner_loop import InnerLoop
from sb3_maml.common.linear_baseline import baseline_features, fit_linear_baseline
from sb3_maml.common.losses import inner_loss, surrogate_loss
from sb3_maml.common.policies import MAMLPolicy, gaussian_kl, gaussian_log_prob
from sb3_maml.common.sampler import Episodes
from sb3_maml.maml.objective import MetaObjective
from sb3_maml.maml.trpo import conjugate_gradient, trpo_step

ALPHA = 0.3
OBS_DIM, ACT_DIM, N_TASKS, N = 3, 2, 3, 40


def small_policy(seed: int = 0, hidden: int = 6) -> MAMLPolicy:
    """float64 MAMLPolicy with tanh hidden units (smooth, so finite differences are exact to O(eps^2))."""
    th.manual_seed(seed)
    policy = MAMLPolicy(
        spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
        spaces.Box(-1, 1, (ACT_DIM,), np.float32),
        lambda _: 1e-3,
        net_arch=dict(pi=[hidden, hidden], vf=[]),
        activation_fn=nn.Tanh,
        log_std_init=-0.3,
    )
    return policy.double()


def random_batch(seed: int) -> Batch:
    g = th.Generator().manual_seed(seed)
    mask = (th.rand(N_TASKS, N, generator=g, dtype=th.float64) > 0.2).double()
    return Batch(
        obs=th.randn(N_TASKS, N, OBS_DIM, generator=g, dtype=th.float64),
        actions=th.randn(N_TASKS, N, ACT_DIM, generator=g, dtype=th.float64),
        advantages=th.randn(N_TASKS, N, generator=g, dtype=th.float64) * mask,
        mask=mask,
    )


def log_prob(policy: MAMLPolicy, params: th.Tensor, batch: Batch) -> th.Tensor:
    mean, log_std = policy.mean_log_std(params, batch.obs)
    return gaussian_log_prob(mean, log_std, batch.actions)


def make_objective(
    policy: MAMLPolicy,
    kind: str,
    first_order: bool,
    inner_batches: list[Batch],
    valid: Batch,
    closed_form: bool | None = None,
    alpha: float | th.Tensor = ALPHA,
    **kwargs,
) -> MetaObjective:
    loop = InnerLoop(derivatives_for(policy, closed_form), alpha, kind)
    theta = policy.get_flat_actor_params()
    return objective_from_batches(loop, theta, inner_batches, valid, first_order, **kwargs)


def per_parameter_alpha(policy: MAMLPolicy) -> th.Tensor:
    """Meta-SGD's step sizes: one per parameter, spread around ALPHA."""
    g = th.Generator().manual_seed(7)
    n = policy.get_flat_actor_params().numel()
    return ALPHA * th.exp(0.5 * th.randn(n, generator=g, dtype=th.float64))


def build_objective(
    kind: str, first_order: bool, n_steps: int = 1, seed: int = 0, per_parameter: bool = False
):
    policy = small_policy(seed)
    theta = policy.get_flat_actor_params()
    inner = [random_batch(seed + 10 + k) for k in range(n_steps)]
    alpha = per_parameter_alpha(policy) if per_parameter else ALPHA
    return (
        policy,
        theta,
        make_objective(policy, kind, first_order, inner, random_batch(seed + 99), alpha=alpha),
    )


def reference_adapt(
    policy: MAMLPolicy, objective: MetaObjective, theta: th.Tensor, create_graph: bool
) -> th.Tensor:
    """theta'(theta) written out: K plain gradient steps on the stored inner batches."""
    params = theta.expand(N_TASKS, -1)
    kind, alpha = objective.inner_loop.inner_loss, objective.inner_loop.fast_lr
    with th.enable_grad():
        for step in objective.steps:
            batch, old = step.batch, step.old_log_prob
            if not params.requires_grad:
                params = params.detach().requires_grad_()
            lp = log_prob(policy, params, batch)
            loss = inner_loss(lp, old, batch.advantages, batch.mask, kind).sum()
            (grad,) = th.autograd.grad(loss, params, create_graph=create_graph)
            params = params - alpha * grad
    return params if create_graph else params.detach()


def masked_mean_kl(policy: MAMLPolicy, old_params: th.Tensor, params: th.Tensor, batch: Batch) -> th.Tensor:
    """Task mean of the masked state-mean KL(pi_old || pi_new); the old parameters are held constant."""
    with th.no_grad():
        old_mean, old_log_std = policy.mean_log_std(old_params, batch.obs)
    mean, log_std = policy.mean_log_std(params, batch.obs)
    kl = gaussian_kl(old_mean, old_log_std, mean, log_std)
    return ((kl * batch.mask).sum(1) / batch.mask.sum(1)).mean()


def central_difference(fn, x: th.Tensor, v: th.Tensor, eps: float = 1e-5) -> th.Tensor:
    """(fn(x + eps v) - fn(x - eps v)) / (2 eps): a directional derivative independent of autograd."""
    return (fn(x + eps * v) - fn(x - eps * v)) / (2 * eps)


def kl_hessian_by_finite_differences(
    policy: MAMLPolicy, objective: MetaObjective, theta_old: th.Tensor, v: th.Tensor
) -> th.Tensor:
    """The mean KL's Hessian through the adaptation times v, as central differences of its gradient (the
    KL relative to the adapted policy at theta_old, as a function of theta, written out by autograd)."""

    def grad_kl(point: th.Tensor) -> th.Tensor:
        point = point.clone().requires_grad_()
        old = reference_adapt(policy, objective, theta_old, False)
        new = reference_adapt(policy, objective, point, True)
        return th.autograd.grad(masked_mean_kl(policy, old, new, objective.valid_batch), point)[0]

    return central_difference(grad_kl, theta_old, v)


@pytest.mark.parametrize(
    ("kind", "n_steps", "per_parameter"),
    [("reinforce", 1, False), ("lvc", 1, False), ("lvc", 2, False), ("lvc", 2, True)],
)
def test_kl_hvp_matches_finite_difference_of_the_gradient(kind, n_steps, per_parameter):
    policy, theta, objective = build_objective(kind, False, n_steps, per_parameter=per_parameter)
    g = th.Generator().manual_seed(1)
    v = th.randn(theta.shape, generator=g, dtype=th.float64)
    fd = kl_hessian_by_finite_differences(policy, objective, theta.detach(), v)
    hvp = objective.kl_hvp(v)
    assert th.linalg.norm(hvp - fd) / th.linalg.norm(fd) < 1e-4
    # The second-order term matters: the Fisher alone (first-order curvature) is measurably different.
    _, _, first = build_objective(kind, True, n_steps, per_parameter=per_parameter)
    assert th.linalg.norm(first.kl_hvp(v) - fd) / th.linalg.norm(fd) > 1e-3


@pytest.mark.parametrize(("kind", "per_parameter"), [("reinforce", False), ("lvc", False), ("lvc", True)])
def test_meta_gradient_matches_finite_difference_of_the_loss(kind, per_parameter):
    _, theta, objective = build_objective(kind, first_order=False, per_parameter=per_parameter)
    g = th.Generator().manual_seed(2)
    v = th.randn(theta.shape, generator=g, dtype=th.float64)
    fd = central_difference(lambda p: objective.loss_and_kl(p)[0], theta, v, eps=1e-6)
    assert objective.gradient() @ v == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize(
    ("kind", "n_steps", "first_order", "per_parameter"),
    [
        ("reinforce", 1, False, True),
        ("lvc", 2, False, True),
        ("lvc", 1, True, True),
        ("lvc", 2, False, False),
    ],
)
def test_step_size_gradient_matches_finite_difference_of_the_loss(kind, n_steps, first_order, per_parameter):
    """Meta-SGD's derivative: the surrogate as a function of the step sizes alone (theta fixed, the same
    inner batches), differentiated numerically; a scalar alpha's derivative is the entries' sum."""
    policy, theta, objective = build_objective(kind, first_order, n_steps, per_parameter=per_parameter)
    loop = objective.inner_loop
    alpha = loop.fast_lr if per_parameter else th.full_like(theta, ALPHA)
    u = th.randn(theta.shape, generator=th.Generator().manual_seed(3), dtype=th.float64)

    def loss_at(step_sizes: th.Tensor) -> th.Tensor:
        objective.inner_loop = InnerLoop(loop.derivatives, step_sizes, loop.inner_loss)
        return th.tensor(objective.loss_and_kl(theta)[0], dtype=th.float64)

    fd = central_difference(loss_at, alpha, u * alpha, eps=1e-5)
    assert objective.fast_lr_gradient() @ (u * alpha) == pytest.approx(float(fd), rel=1e-5)
    if n_steps == 2:  # the first step's effect through the second step's Jacobian matters
        _, _, first = build_objective(kind, True, n_steps, per_parameter=per_parameter)
        assert first.fast_lr_gradient() @ (u * alpha) != pytest.approx(float(fd), rel=1e-3)


@pytest.mark.parametrize("closed_form", [True, False])
def test_no_inner_step_is_multi_task_trpo(closed_form):
    # num_inner_steps=0 (the pretrained baseline): theta' = theta, so the gradient and the KL Hessian are
    # those of the plain surrogate and KL at theta, checked by finite differences.
    policy = small_policy(0)
    theta = policy.get_flat_actor_params()
    objective = make_objective(policy, "lvc", False, [], random_batch(99), closed_form)
    v = th.randn(theta.shape, generator=th.Generator().manual_seed(3), dtype=th.float64)
    fd = central_difference(lambda p: objective.loss_and_kl(p)[0], theta, v, eps=1e-6)
    assert objective.gradient() @ v == pytest.approx(fd, rel=1e-6)
    batch, theta_old = objective.valid_batch, theta.detach().expand(N_TASKS, -1)

    def grad_kl(point: th.Tensor) -> th.Tensor:
        point = point.clone().requires_grad_()
        kl = masked_mean_kl(policy, theta_old, point.expand(N_TASKS, -1), batch)
        return th.autograd.grad(kl, point)[0]

    fd_hvp = central_difference(grad_kl, theta.detach(), v)
    assert th.linalg.norm(objective.kl_hvp(v) - fd_hvp) / th.linalg.norm(fd_hvp) < 1e-4


def test_first_order_drops_exactly_the_second_order_term():
    policy, theta, second = build_objective("lvc", first_order=False)
    _, _, first = build_objective("lvc", first_order=True)
    adapted = second.adapted_params
    v = second.valid_batch
    # Per-task gradient of the surrogate at the adapted parameters, and dense inner Hessians.
    adapted_leaf = adapted.clone().requires_grad_()
    lp = log_prob(policy, adapted_leaf, v)
    outer = surrogate_loss(lp, lp.detach(), v.advantages, v.mask).mean()
    (u,) = th.autograd.grad(outer, adapted_leaf)  # includes the 1/M of the mean
    batch, old = second.steps[0].batch, second.steps[0].old_log_prob

    def task_inner_loss(flat: th.Tensor, m: int) -> th.Tensor:
        mean, log_std = policy.mean_log_std(flat, batch.obs[m])
        lp_m = gaussian_log_prob(mean, log_std, batch.actions[m])
        return inner_loss(lp_m[None], old[m][None], batch.advantages[m][None], batch.mask[m][None], "lvc")[0]

    hessians = [
        th.autograd.functional.hessian(lambda f, m=m: task_inner_loss(f, m), theta) for m in range(N_TASKS)
    ]
    second_order_term = -ALPHA * sum(h @ u[m] for m, h in enumerate(hessians))
    th.testing.assert_close(first.gradient(), u.sum(0))
    th.testing.assert_close(second.gradient() - first.gradient(), second_order_term)

    # And the first-order KL curvature is the task-mean Fisher at the adapted parameters.
    def task_kl(flat: th.Tensor, m: int) -> th.Tensor:
        with th.no_grad():
            old_mean, old_log_std = policy.mean_log_std(adapted[m], v.obs[m])
        mean, log_std = policy.mean_log_std(flat, v.obs[m])
        kl = gaussian_kl(old_mean, old_log_std, mean, log_std)
        return (kl * v.mask[m]).sum() / v.mask[m].sum()

    vec = th.randn(theta.shape, generator=th.Generator().manual_seed(3), dtype=th.float64)
    fishers = [
        th.autograd.functional.hessian(lambda f, m=m: task_kl(f, m), adapted[m]) for m in range(N_TASKS)
    ]
    th.testing.assert_close(first.kl_hvp(vec), sum(f @ vec for f in fishers) / N_TASKS)


def test_conjugate_gradient_solves_random_spd_system():
    g = th.Generator().manual_seed(0)
    q = th.randn(30, 30, generator=g, dtype=th.float64)
    a = q @ q.T + 0.5 * th.eye(30, dtype=th.float64)
    b = th.randn(30, generator=g, dtype=th.float64)
    x, ax = conjugate_gradient(lambda v: a @ v, b, max_iter=200, residual_tol=1e-20)
    th.testing.assert_close(x, th.linalg.solve(a, b), rtol=1e-7, atol=1e-9)
    th.testing.assert_close(ax, a @ x)
    # Ten iterations (TRPO's setting): the accumulated product is still A x of the returned x.
    x10, ax10 = conjugate_gradient(lambda v: a @ v, b, max_iter=10)
    th.testing.assert_close(ax10, a @ x10)
    assert th.count_nonzero(conjugate_gradient(lambda v: a @ v, th.zeros(30, dtype=th.float64))[0]) == 0


def test_accepted_trpo_step_respects_the_trust_region_and_improves():
    policy, theta, objective = build_objective("lvc", first_order=False)
    max_kl = 1e-3
    result = trpo_step(
        theta, objective.loss_old, objective.gradient(), objective.kl_hvp, objective.loss_and_kl, max_kl
    )
    assert result.accepted
    # Re-evaluate independently of the line search's own numbers.
    new_loss, _ = objective.loss_and_kl(result.params)
    assert new_loss < objective.loss_old
    old, new = (reference_adapt(policy, objective, p, False) for p in (theta.detach(), result.params))
    kl = float(masked_mean_kl(policy, old, new, objective.valid_batch))
    assert 0 < kl <= max_kl
    assert not th.equal(result.params, theta)


@pytest.mark.parametrize("where", ["loss", "gradient", "line_search"])
def test_non_finite_values_are_rejected_with_parameters_unchanged(where):
    _, theta, objective = build_objective("lvc", first_order=False)
    loss, grad = objective.loss_old, objective.gradient()
    loss_and_kl = objective.loss_and_kl
    if where == "loss":
        loss = float("nan")
    elif where == "gradient":
        grad = grad.clone()
        grad[0] = float("inf")
    else:
        loss_and_kl = lambda _: (float("nan"), 0.0)  # noqa: E731
    result = trpo_step(theta, loss, grad, objective.kl_hvp, loss_and_kl, 0.01)
    assert not result.accepted
    assert th.equal(result.params, theta)
    # Flagged whatever the stage: a NaN/inf is never reported as "no improving step" alone.
    assert result.nonfinite and "non-finite" in result.reason
    if where == "line_search":
        assert result.nonfinite_trials == 15


def test_partly_non_finite_line_search_counts_the_non_finite_trials():
    _, theta, objective = build_objective("lvc", first_order=False)
    calls = []

    def loss_and_kl(params):  # the two largest steps are NaN, the rest do not improve
        calls.append(1)
        return (float("nan"), 0.0) if len(calls) <= 2 else (objective.loss_old + 1.0, 0.0)

    result = trpo_step(theta, objective.loss_old, objective.gradient(), objective.kl_hvp, loss_and_kl, 0.01)
    assert not result.accepted and result.nonfinite and result.nonfinite_trials == 2
    assert "2 non-finite" in result.reason
    clean = trpo_step(
        theta, objective.loss_old, objective.gradient(), objective.kl_hvp, objective.loss_and_kl, 0.01
    )
    assert clean.accepted and not clean.nonfinite and clean.nonfinite_trials == 0


def test_lvc_and_reinforce_same_gradient_different_hessian_on_gaussian_bandit():
    """One-step bandit a ~ N(mu, sigma^2), r(a) = -(a - c)^2: E[r] = -((mu - c)^2 + sigma^2), so the
    exact Hessian in (mu, log sigma) is diag(-2, -4 sigma^2). LVC's estimate is unbiased for it (the
    importance-sampled objective equals E[r] in expectation for every theta); REINFORCE's is not: its
    expectation misses E[grad log pi grad log pi^T r]."""
    mu, log_sigma, c, n = 0.5, -0.2, 0.1, 400_000
    g = th.Generator().manual_seed(0)
    actions = mu + math.exp(log_sigma) * th.randn(1, n, 1, generator=g, dtype=th.float64)
    rewards = -((actions[..., 0] - c) ** 2)
    mask = th.ones(1, n, dtype=th.float64)
    theta0 = th.tensor([mu, log_sigma], dtype=th.float64)
    old = gaussian_log_prob(theta0[:1].view(1, 1, 1), theta0[1:], actions).detach()

    def objective(theta: th.Tensor, kind: str) -> th.Tensor:
        lp = gaussian_log_prob(theta[:1].view(1, 1, 1), theta[1:], actions)
        return -inner_loss(lp, old, rewards, mask, kind)[0]  # the estimated expected return

    grads = {}
    hessians = {}
    for kind in ("lvc", "reinforce"):
        t = theta0.clone().requires_grad_()
        grads[kind] = th.autograd.grad(objective(t, kind), t)[0]
        hessians[kind] = th.autograd.functional.hessian(lambda t, kind=kind: objective(t, kind), theta0)
    assert th.equal(grads["lvc"], grads["reinforce"])
    exact = th.diag(th.tensor([-2.0, -4.0 * math.exp(2 * log_sigma)], dtype=th.float64))
    th.testing.assert_close(hessians["lvc"], exact, atol=0.03, rtol=0.0)
    assert th.linalg.norm(hessians["reinforce"] - exact) > 1.0
    # The expected exact gradient, as a sanity check of the estimator (both agree with it).
    exact_grad = th.tensor([-2 * (mu - c), -2 * math.exp(2 * log_sigma)], dtype=th.float64)
    th.testing.assert_close(grads["lvc"], exact_grad, atol=0.01, rtol=0.0)


def test_linear_baseline_recovers_a_linear_target():
    g = th.Generator().manual_seed(0)
    obs = th.randn(2, 300, 3, generator=g, dtype=th.float64)
    t = th.arange(300, dtype=th.float64).remainder(50).expand(2, 300)
    features = baseline_features(obs, t)
    w_true = th.randn(2, features.shape[-1], generator=g, dtype=th.float64)
    targets = (features @ w_true.unsqueeze(-1)).squeeze(-1)
    w = fit_linear_baseline(features, targets, th.ones(2, 300, dtype=th.float64))
    th.testing.assert_close((features @ w.unsqueeze(-1)).squeeze(-1), targets, atol=1e-4, rtol=1e-4)


def degenerate_episodes(kind: str) -> Episodes:
    m, t, b, d = 2, 5, 3, 4
    obs = np.zeros((m, t, b, d), np.float32)
    rewards = np.ones((m, t, b), np.float32)
    mask = np.ones((m, t, b), np.float32)
    if kind == "one_step":
        t, b = 1, 1
        obs, rewards, mask = obs[:, :1, :1] + 3.0, rewards[:, :1, :1], mask[:, :1, :1]
    elif kind == "constant_returns":
        rewards = np.zeros((m, t, b), np.float32)
        obs = np.random.default_rng(0).normal(size=(m, t, b, d)).astype(np.float32)
    nan = np.full((m, b), np.nan)
    return Episodes(obs, np.zeros((m, t, b, 2), np.float32), rewards, mask, nan, nan)


@pytest.mark.parametrize("kind", ["zero_obs", "constant_returns", "one_step"])
def test_linear_baseline_is_finite_on_degenerate_data(kind):
    episodes = degenerate_episodes(kind)
    batch = process_episodes(episodes, gamma=0.99, gae_lambda=1.0, normalize_advantages=True)
    assert th.isfinite(batch.advantages).all()
    obs = th.as_tensor(episodes.obs).flatten(1, 2)
    features = baseline_features(obs, th.zeros(obs.shape[:2]))
    w = fit_linear_baseline(features, th.ones(obs.shape[:2]), th.ones(obs.shape[:2]))
    assert th.isfinite(w).all()


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs CUDA")
def test_linear_baseline_runs_on_the_features_device():
    features = th.randn(2, 50, 6, device="cuda")
    w = fit_linear_baseline(features, th.randn(2, 50, device="cuda"), th.ones(2, 50, device="cuda"))
    assert w.device == features.device and th.isfinite(w).all()


def build_subsampled(kind: str, n_steps: int, fraction: float, seed: int = 0, rng_seed: int = 5):
    """``build_objective`` with ``cg_subsample=fraction`` and 8 episodes (of 5 rows) per task."""
    policy = small_policy(seed)
    theta = policy.get_flat_actor_params()
    episode = (th.arange(N) // 5).expand(N_TASKS, -1)
    inner = [dataclasses.replace(random_batch(seed + 10 + k), episode=episode) for k in range(n_steps)]
    valid = dataclasses.replace(random_batch(seed + 99), episode=episode)
    th.manual_seed(rng_seed)  # the inner steps draw nothing: the subsets come from this seed
    return policy, theta, make_objective(policy, kind, False, inner, valid, cg_subsample=fraction)


def test_cg_subsample_one_is_exactly_the_default_path():
    _, theta, default = build_objective("lvc", first_order=False, n_steps=2)
    th.manual_seed(3)
    state = th.get_rng_state()
    _, _, explicit = build_subsampled("lvc", 2, 1.0, rng_seed=3)
    v = th.randn(theta.shape, generator=th.Generator().manual_seed(1), dtype=th.float64)
    # (build_subsampled adds episode ids: with cg_subsample=1.0 they are unused and no RNG is drawn)
    assert th.equal(th.get_rng_state(), state)
    assert th.equal(default.kl_hvp(v), explicit.kl_hvp(v))
    assert th.equal(default.gradient(), explicit.gradient())
    assert default.loss_and_kl(theta + 1e-3 * v) == explicit.loss_and_kl(theta + 1e-3 * v)


@pytest.mark.parametrize(("kind", "n_steps"), [("reinforce", 1), ("lvc", 1), ("lvc", 2)])
def test_subsampled_kl_hvp_is_the_kl_hessian_on_the_chosen_episodes(kind, n_steps):
    fraction = 0.25  # 2 of 8 episodes per task
    policy, theta, objective = build_subsampled(kind, n_steps, fraction, rng_seed=7)
    _, _, full = build_objective(kind, first_order=False, n_steps=n_steps)
    # Gradient and line-search values stay on the full batches.
    assert th.equal(objective.gradient(), full.gradient())
    v = th.randn(theta.shape, generator=th.Generator().manual_seed(1), dtype=th.float64)
    assert objective.loss_and_kl(theta + 1e-3 * v) == full.loss_and_kl(theta + 1e-3 * v)

    # Replay the RNG to get the chosen episodes: inner batches in order, then the validation batch.
    th.manual_seed(7)
    subsets = [step.batch.subsample_episodes(fraction) for step in objective.steps]
    valid_sub, _ = objective.valid_batch.subsample_episodes(fraction)
    for sub, _ in [*subsets, (valid_sub, None)]:  # two episodes per task
        assert all(ep[m > 0].unique().numel() == 2 for ep, m in zip(sub.episode, sub.mask, strict=True))
    theta_old = theta.detach()
    points = [theta_old.expand(N_TASKS, -1)]  # theta^k at theta_old, on the full batches
    for step in objective.steps:
        params = points[-1].clone().requires_grad_()
        lp = log_prob(policy, params, step.batch)
        loss = inner_loss(lp, step.old_log_prob, step.batch.advantages, step.batch.mask, kind).sum()
        points.append((params - ALPHA * th.autograd.grad(loss, params)[0]).detach())

    def sub_grad(k: int, params: th.Tensor) -> th.Tensor:
        sub, index = subsets[k]
        old = th.gather(objective.steps[k].old_log_prob, 1, index)
        lp = log_prob(policy, params, sub)
        loss = inner_loss(lp, old, sub.advantages, sub.mask, kind).sum()
        return th.autograd.grad(loss, params, create_graph=True)[0]

    offsets = [
        (sub_grad(k, points[k].clone().requires_grad_()) - (points[k] - points[k + 1]) / ALPHA).detach()
        for k in range(n_steps)
    ]  # phi(theta) below passes through theta'_old with the subsets' Jacobian

    def grad_kl(point: th.Tensor) -> th.Tensor:
        point = point.clone().requires_grad_()
        params = point.expand(N_TASKS, -1)
        for k in range(n_steps):
            params = params - ALPHA * (sub_grad(k, params) - offsets[k])
        return th.autograd.grad(masked_mean_kl(policy, points[-1], params, valid_sub), point)[0]

    fd = central_difference(grad_kl, theta_old, v)
    hvp = objective.kl_hvp(v)
    assert th.linalg.norm(hvp - fd) / th.linalg.norm(fd) < 1e-4
    assert th.linalg.norm(full.kl_hvp(v) - fd) / th.linalg.norm(fd) > 1e-3  # it is a different matrix


def _select_tasks(batch: Batch, keep: list[int]) -> Batch:
    return dataclasses.replace(
        batch,
        obs=batch.obs[keep],
        actions=batch.actions[keep],
        advantages=batch.advantages[keep],
        mask=batch.mask[keep],
        episode=None if batch.episode is None else batch.episode[keep],
    )


@pytest.mark.parametrize(("kind", "where"), [("lvc", "valid"), ("lvc", "inner"), ("reinforce", "inner")])
@pytest.mark.parametrize("closed_form", [None, False])
def test_a_task_without_data_leaves_the_meta_objective(kind, where, closed_form):
    """A task whose validation or inner batch has no valid step (all its episodes dropped) weighs 0: the
    objective equals the one built on the other tasks alone."""
    policy = small_policy(0)
    theta = policy.get_flat_actor_params()
    inner, valid = [random_batch(10), random_batch(11)], random_batch(99)
    emptied = valid if where == "valid" else inner[1]
    emptied.mask[1] = 0
    emptied.advantages[1] = 0
    full = make_objective(policy, kind, False, inner, valid, closed_form)
    keep = [0, 2]
    ref = make_objective(
        policy, kind, False, [_select_tasks(b, keep) for b in inner], _select_tasks(valid, keep), closed_form
    )
    v = th.randn(theta.shape, generator=th.Generator().manual_seed(1), dtype=th.float64)
    th.testing.assert_close(full.gradient(), ref.gradient(), rtol=1e-10, atol=1e-12)
    th.testing.assert_close(full.kl_hvp(v), ref.kl_hvp(v), rtol=1e-10, atol=1e-12)
    assert full.loss_old == pytest.approx(ref.loss_old, rel=1e-12, abs=1e-14)
    for a, b in zip(full.loss_and_kl(theta + 1e-2 * v), ref.loss_and_kl(theta + 1e-2 * v), strict=True):
        assert a == pytest.approx(b, rel=1e-10, abs=1e-14)


def test_subsampling_draws_only_episodes_that_have_rows():
    batch = dataclasses.replace(random_batch(3), episode=(th.arange(N) // 5).expand(N_TASKS, -1))
    batch.mask[0, 5:] = 0  # task 0 keeps one episode of 8 (the others were dropped)
    batch.mask[0, :5] = 1
    for seed in range(20):
        th.manual_seed(seed)
        sub, _ = batch.subsample_episodes(0.25)
        assert sub.mask[0].sum() == 5  # that episode, every time: never an empty draw
        assert all(sub.mask[m].sum() > 0 for m in range(N_TASKS))
