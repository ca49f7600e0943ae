"""The sampling phase against plain references: discounted returns, GAE, the linear baseline's ridge fit,
packing (``process_episodes``), the sampler's assembly of rounds and its Gaussian action draws."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from torch import nn

from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml.common.batch import discounted_returns, gae_advantages, process_episodes
from sb3_maml.common.linear_baseline import (
    RIDGES,
    baseline_features,
    fit_linear_baseline,
    linear_baseline_values,
    ridge_solve,
)
from sb3_maml.common.policies import MAMLPolicy
from sb3_maml.common.sampler import Episodes, Round, TaskSampler

GAMMA, LAMBDA = 0.97, 0.9


def random_episodes(seed: int, m: int = 3, t: int = 12, b: int = 5, d: int = 3) -> Episodes:
    """Padded episodes of random lengths (a one-step one and a full-length one among them)."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, t + 1, size=(m, b))
    lengths[0, 0], lengths[-1, -1] = 1, t
    mask = (np.arange(t)[None, :, None] < lengths[:, None, :]).astype(np.float32)
    obs = (4.0 * rng.normal(size=(m, t, b, d))).astype(np.float32)  # some beyond the clip at 10
    rewards = rng.normal(size=(m, t, b)).astype(np.float32) * mask
    actions = rng.normal(size=(m, t, b, 2)).astype(np.float32)
    nan = np.full((m, b), np.nan)
    return Episodes(obs, actions, rewards, mask, nan, nan)


def reference_discounted(x: np.ndarray, lengths: np.ndarray, discount: float) -> np.ndarray:
    """out[m, t, b] = sum_k discount^k x[m, t + k, b] over the rest of episode (m, b), by explicit sums."""
    out = np.zeros(x.shape, np.float64)
    for m, b in np.ndindex(*lengths.shape):
        n = lengths[m, b]
        for t in range(n):
            out[m, t, b] = sum(discount**k * float(x[m, t + k, b]) for k in range(n - t))
    return out


def reference_features(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
    clipped, al = np.clip(obs, -10.0, 10.0), t[..., None] / 100.0
    return np.concatenate([clipped, clipped**2, al, al**2, al**3, np.ones_like(al)], axis=-1)


def ridge_reference(x: np.ndarray, y: np.ndarray, ridge: float = 1e-5) -> np.ndarray:
    return np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ y)


def test_discounted_returns_and_gae_match_explicit_sums():
    episodes = random_episodes(0)
    lengths = episodes.lengths
    rewards, mask = (
        th.as_tensor(episodes.rewards, dtype=th.float64),
        th.as_tensor(episodes.mask, dtype=th.float64),
    )
    expected = reference_discounted(episodes.rewards, lengths, GAMMA)
    np.testing.assert_allclose(
        discounted_returns(rewards, mask, GAMMA).numpy(), expected, rtol=1e-12, atol=1e-12
    )
    # float32, as MAML runs it: rounding only
    returns32 = discounted_returns(rewards.float(), mask.float(), GAMMA).numpy()
    np.testing.assert_allclose(returns32, expected, rtol=1e-5, atol=1e-5)

    values = np.random.default_rng(1).normal(size=rewards.shape) * episodes.mask
    next_values = np.concatenate([values[:, 1:], np.zeros_like(values[:, :1])], axis=1)
    deltas = episodes.rewards + GAMMA * next_values - values  # V after an episode's last step is 0
    expected = reference_discounted(deltas, lengths, GAMMA * LAMBDA)
    advantages = gae_advantages(rewards, th.as_tensor(values), mask, GAMMA, LAMBDA).numpy()
    np.testing.assert_allclose(advantages, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("mask_kind", ["ones", "prefix", "scattered"])
def test_fit_linear_baseline_matches_ridge_least_squares(mask_kind):
    rng = np.random.default_rng(2)
    features = rng.normal(size=(3, 40, 6))
    targets = np.einsum("mnf,mf->mn", features, rng.normal(size=(3, 6))) + rng.normal(size=(3, 40))
    if mask_kind == "ones":
        mask = np.ones((3, 40))
    elif mask_kind == "prefix":
        mask = (np.arange(40)[None] < np.array([[40], [23], [9]])).astype(np.float64)
    else:
        mask = (rng.random((3, 40)) < 0.6).astype(np.float64)
    weights = fit_linear_baseline(th.as_tensor(features), th.as_tensor(targets), th.as_tensor(mask)).numpy()
    for m in range(3):
        rows = mask[m] == 1
        np.testing.assert_allclose(
            weights[m], ridge_reference(features[m, rows], targets[m, rows]), rtol=1e-9
        )
        lstsq = np.linalg.lstsq(features[m, rows], targets[m, rows], rcond=None)[0]
        np.testing.assert_allclose(weights[m], lstsq, rtol=1e-4, atol=1e-5)


def test_linear_baseline_values_match_the_reference_fit_on_valid_rows():
    rng = np.random.default_rng(3)
    obs = 3.0 * rng.normal(size=(3, 60, 2))
    t = rng.integers(0, 300, size=(3, 60)).astype(np.float64)
    targets = rng.normal(size=(3, 60))
    counts = [60, 41, 25]
    mask = (np.arange(60)[None] < np.array(counts)[:, None]).astype(np.float64)
    values = linear_baseline_values(
        th.as_tensor(obs), th.as_tensor(t), th.as_tensor(targets), th.as_tensor(mask)
    )
    features = reference_features(obs, t)
    np.testing.assert_allclose(
        baseline_features(th.as_tensor(obs), th.as_tensor(t)).numpy(), features, rtol=1e-14
    )
    for m, n in enumerate(counts):
        expected = features[m, :n] @ ridge_reference(features[m, :n], targets[m, :n])
        np.testing.assert_allclose(values[m, :n].numpy(), expected, rtol=1e-7, atol=1e-9)
        assert (values[m, n:] == 0).all()
    holes = mask.copy()
    holes[0, 3] = 0.0
    with pytest.raises(ValueError, match="packed"):
        linear_baseline_values(th.as_tensor(obs), th.as_tensor(t), th.as_tensor(targets), th.as_tensor(holes))


@pytest.mark.parametrize("shape", [(2, 200, 2), (3, 301, 7), (4, 4001, 20)])  # each misaligned before
def test_a_tasks_linear_baseline_does_not_depend_on_its_place_in_the_batch(shape):
    # Float32, as training fits it. MKL rounds a matrix product on a misaligned address differently, so a
    # task fitted at index m > 0 of a batch gave other bits than fitted alone (what a data-parallel rank
    # does with its block): 1e-6 in the values, 1e-2 in the parameters after a few meta-iterations.
    n_tasks, n_rows, d = shape
    gen = th.Generator().manual_seed(5)
    obs = th.randn(n_tasks, n_rows, d, generator=gen)
    t = (th.arange(n_rows) % 100).float().expand(n_tasks, n_rows).contiguous()
    targets = th.randn(n_tasks, n_rows, generator=gen)
    counts = th.tensor([n_rows - 3 * m for m in range(n_tasks)])
    mask = (th.arange(n_rows) < counts[:, None]).float()
    values = linear_baseline_values(obs, t, targets, mask)
    weights = fit_linear_baseline(baseline_features(obs, t), targets, mask)
    for m in range(n_tasks):
        alone = slice(m, m + 1)
        assert th.equal(
            linear_baseline_values(obs[alone], t[alone], targets[alone], mask[alone])[0], values[m]
        )
        assert th.equal(
            fit_linear_baseline(baseline_features(obs[alone], t[alone]), targets[alone], mask[alone])[0],
            weights[m],
        )


def test_ridge_solve_takes_the_smallest_ridge_that_works_in_turn():
    """Bisection over the ridges gives what trying them in turn gives, down to no ridge at all."""
    rng = np.random.default_rng(4)
    q = np.linalg.qr(rng.normal(size=(6, 6, 6)))[0]
    smallest = [1.0, -5e-4, -0.05, -3.0, -50.0, -1e3]  # smallest eigenvalue of each task's matrix
    eigenvalues = np.concatenate([np.array(smallest)[:, None], rng.uniform(1.0, 5.0, (6, 5))], axis=1)
    xtx = np.einsum("mij,mj,mkj->mik", q, eigenvalues, q)
    xty = rng.normal(size=(6, 6))
    weights = ridge_solve(th.as_tensor(xtx), th.as_tensor(xty)).numpy()
    for m in range(6):
        expected = np.zeros(6)
        for ridge in RIDGES:
            try:
                np.linalg.cholesky(xtx[m] + ridge * np.eye(6))
            except np.linalg.LinAlgError:
                continue
            expected = np.linalg.solve(xtx[m] + ridge * np.eye(6), xty[m])
            break
        np.testing.assert_allclose(weights[m], expected, rtol=1e-9, atol=1e-12)
    assert (weights[-1] == 0).all()  # -1e3: beyond the largest ridge
    nan = ridge_solve(th.full((1, 3, 3), float("nan"), dtype=th.float64), th.ones(1, 3, dtype=th.float64))
    assert (nan == 0).all()


def test_process_episodes_matches_a_reference_pipeline():
    episodes = random_episodes(5)
    batch = process_episodes(episodes, GAMMA, LAMBDA, normalize_advantages=True, dtype=th.float64)
    n_tasks, horizon, n_eps = episodes.rewards.shape
    lengths = episodes.lengths
    returns = reference_discounted(episodes.rewards, lengths, GAMMA)
    n_rows = int(episodes.mask.sum((1, 2)).max())
    assert batch.mask.shape == (n_tasks, n_rows)
    for m in range(n_tasks):
        # Packed rows: the task's valid steps in (t, episode) order.
        steps = [(t, b) for t in range(horizon) for b in range(n_eps) if episodes.mask[m, t, b]]
        t_idx, b_idx = np.array(steps).T
        np.testing.assert_array_equal(batch.mask[m].numpy(), np.arange(n_rows) < len(steps))
        valid = slice(0, len(steps))
        np.testing.assert_array_equal(batch.obs[m, valid].numpy(), episodes.obs[m, t_idx, b_idx])
        np.testing.assert_array_equal(batch.actions[m, valid].numpy(), episodes.actions[m, t_idx, b_idx])
        np.testing.assert_array_equal(batch.episode[m, valid].numpy(), b_idx)
        features = reference_features(
            episodes.obs[m, t_idx, b_idx].astype(np.float64), t_idx.astype(np.float64)
        )
        fitted = features @ ridge_reference(features, returns[m, t_idx, b_idx])
        values = np.zeros((1, horizon, n_eps))
        values[0, t_idx, b_idx] = fitted
        next_values = np.concatenate([values[:, 1:], np.zeros_like(values[:, :1])], axis=1)
        deltas = episodes.rewards[m : m + 1] + GAMMA * next_values - values
        advantages = reference_discounted(deltas, lengths[m : m + 1], GAMMA * LAMBDA)[0, t_idx, b_idx]
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        np.testing.assert_allclose(batch.advantages[m, valid].numpy(), advantages, rtol=1e-6, atol=1e-8)
        assert (batch.advantages[m, len(steps) :] == 0).all()


def test_process_episodes_float32_agrees_with_float64():
    episodes = random_episodes(6, m=4, t=40, b=6)
    batch64 = process_episodes(episodes, GAMMA, LAMBDA, normalize_advantages=True, dtype=th.float64)
    batch32 = process_episodes(episodes, GAMMA, LAMBDA, normalize_advantages=True)
    assert batch32.advantages.dtype == th.float32
    np.testing.assert_allclose(batch32.advantages.numpy(), batch64.advantages.numpy(), atol=1e-3)


def test_assemble_puts_each_job_of_each_round_in_its_column():
    """3 tasks x 4 episodes on 5 slots: rounds of 5, 5 and 2 jobs (3 idle slots), tasks split across
    rounds; every step past a round's end is zero."""
    rng = np.random.default_rng(7)
    n_tasks, n_eps, n_envs, d = 3, 4, 5, 2
    rounds = []
    for start, t_round in ((0, 6), (5, 9), (10, 4)):
        lengths = rng.integers(1, t_round + 1, n_envs)
        lengths[0] = t_round
        lengths[min(n_envs, n_tasks * n_eps - start) :] = 0  # idle slots
        buffers = (
            rng.normal(size=(t_round, n_envs, d)).astype(np.float32),
            rng.normal(size=(t_round, n_envs, 2)).astype(np.float32),
            rng.normal(size=(t_round, n_envs)).astype(np.float32),
        )
        flags = rng.random(n_envs), rng.random(n_envs), rng.random(n_envs) < 0.5
        final = rng.normal(size=(n_envs, d)).astype(np.float32)
        rounds.append(Round(start, *buffers, lengths, *flags, final))
    episodes = TaskSampler.assemble(rounds, n_tasks, n_eps)
    horizon = 9
    assert episodes.obs.shape == (n_tasks, horizon, n_eps, d)
    for r in rounds:
        start, r_obs, r_act, r_rew, lengths = r.start, r.obs, r.actions, r.rewards, r.lengths
        r_succ, r_coll, r_trunc, r_final = r.success, r.collision, r.truncated, r.final_obs
        t_round = len(r_obs)
        for slot in range(min(n_envs, n_tasks * n_eps - start)):
            m, b = divmod(start + slot, n_eps)
            valid = (np.arange(t_round) < lengths[slot]).astype(np.float32)
            np.testing.assert_array_equal(episodes.obs[m, :t_round, b], r_obs[:, slot])
            np.testing.assert_array_equal(episodes.actions[m, :t_round, b], r_act[:, slot])
            np.testing.assert_array_equal(episodes.rewards[m, :t_round, b], r_rew[:, slot] * valid)
            np.testing.assert_array_equal(episodes.mask[m, :t_round, b], valid)
            for array in (episodes.obs, episodes.actions, episodes.rewards, episodes.mask):
                assert (array[m, t_round:, b] == 0).all()
            assert episodes.success[m, b] == r_succ[slot] and episodes.collision[m, b] == r_coll[slot]
            assert episodes.truncated[m, b] == r_trunc[slot]
            np.testing.assert_array_equal(episodes.final_obs[m, b], r_final[slot])


@pytest.mark.parametrize("layout", ["grouped", "interleaved", "shared"])
def test_sampler_actions_are_mean_plus_std_times_standard_normal_draws(layout):
    th.manual_seed(0)
    env = Navigation2DVecEnv(6)
    policy = MAMLPolicy(
        env.observation_space,
        env.action_space,
        lambda _: 1e-3,
        net_arch=dict(pi=[8, 8], vf=[]),
        activation_fn=nn.Tanh,
    )
    sampler = TaskSampler(env, policy)
    theta = policy.get_flat_actor_params()
    params = theta + 0.3 * th.randn(3, theta.numel())
    slot_task = {"grouped": [0, 0, 1, 1, 2, 2], "interleaved": [0, 1, 2, 0, 1, 2], "shared": [0] * 6}[layout]
    if layout == "shared":
        params = params[0]
    act = sampler.actor(params, np.array(slot_task))
    obs = np.random.default_rng(8).normal(size=(6, 2)).astype(np.float32)
    th.manual_seed(1)
    actions = act(obs, np.empty((6, 2), np.float32)).copy()
    th.manual_seed(1)
    noise = th.randn(6, 2)
    with th.no_grad():
        for i, m in enumerate(slot_task):
            mean, log_std = policy.mean_log_std(
                params if layout == "shared" else params[m], th.as_tensor(obs[i : i + 1])
            )
            np.testing.assert_allclose(
                actions[i], (mean[0] + th.exp(log_std) * noise[i]).numpy(), rtol=1e-5, atol=1e-6
            )
