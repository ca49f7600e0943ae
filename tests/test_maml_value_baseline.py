"""The learned value baseline (``baseline="value_net"``): GAE with bootstrapped truncations against explicit
sums, the regression it is fitted by, what the sampler records for it, and its place in a MAML zip."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from test_maml_processing import GAMMA, LAMBDA, random_episodes

from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML
from sb3_maml.common.batch import process_episodes
from sb3_maml.common.sampler import TaskSampler
from sb3_maml.common.value_baseline import ValueBaseline


def fake_value(obs: th.Tensor) -> th.Tensor:
    """A fixed nonlinear V(s), standing in for the network."""
    return th.sin(obs[..., 0]) + obs[..., 1] ** 2


def test_value_net_advantages_and_returns_match_explicit_sums_with_bootstrapped_truncations():
    episodes = random_episodes(3)
    rng = np.random.default_rng(3)
    episodes.truncated = rng.random(episodes.lengths.shape) < 0.5
    episodes.final_obs = rng.normal(size=(*episodes.lengths.shape, episodes.obs.shape[-1])).astype(np.float32)
    batch = process_episodes(episodes, GAMMA, LAMBDA, False, dtype=th.float64, value_fn=fake_value)

    values = fake_value(th.as_tensor(episodes.obs, dtype=th.float64)).numpy()
    finals = fake_value(th.as_tensor(episodes.final_obs, dtype=th.float64)).numpy()
    for m, b in np.ndindex(*episodes.lengths.shape):
        n = episodes.lengths[m, b]
        next_v = [values[m, t + 1, b] for t in range(n - 1)] + [
            finals[m, b] if episodes.truncated[m, b] else 0.0
        ]
        deltas = [episodes.rewards[m, t, b] + GAMMA * next_v[t] - values[m, t, b] for t in range(n)]
        expected = [sum((GAMMA * LAMBDA) ** k * deltas[t + k] for k in range(n - t)) for t in range(n)]
        # Packed rows of task m are ordered by (t, b): find episode b's rows.
        got_rows = (batch.episode[m] == b) & (batch.mask[m] > 0)
        np.testing.assert_allclose(batch.advantages[m][got_rows].numpy(), expected, rtol=1e-6, atol=1e-9)
        returns = np.array(expected) + values[m, :n, b]
        np.testing.assert_allclose(batch.returns[m][got_rows].numpy(), returns, rtol=1e-6, atol=1e-9)


def test_linear_baseline_batches_carry_no_value_targets():
    assert process_episodes(random_episodes(0), GAMMA, LAMBDA, True).returns is None


def test_fit_regresses_the_value_head_on_the_returns():
    th.manual_seed(0)
    model = MAML(
        "MlpPolicy",
        Navigation2DVecEnv(4),
        baseline="value_net",
        seed=0,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[32, 32])),
    )
    episodes = random_episodes(1, m=4, t=30, b=8, d=2)
    batch = process_episodes(episodes, GAMMA, LAMBDA, True, value_fn=model.value_baseline)
    batch.returns = fake_value(batch.obs) * batch.mask  # a known target
    vb = ValueBaseline(model.policy, 3e-3, n_epochs=1, batch_size=64)
    first = vb.fit([batch])
    for _ in range(60):
        last = vb.fit([batch])
    assert last < 0.1 * first
    valid = batch.mask > 0
    mse = float(((vb(batch.obs) - batch.returns)[valid] ** 2).mean())
    assert mse == pytest.approx(last, rel=0.5)


def test_fit_rejects_batches_without_value_targets():
    model = MAML("MlpPolicy", Navigation2DVecEnv(4), baseline="value_net")
    with pytest.raises(ValueError, match="TD\\(lambda\\) returns"):
        model.value_baseline.fit([process_episodes(random_episodes(0, d=2), GAMMA, LAMBDA, True)])


def test_sampler_records_truncation_and_the_observation_it_was_cut_at():
    env = Navigation2DVecEnv(6)
    model = MAML("MlpPolicy", env, seed=0, fast_batch_size=3)
    sampler = TaskSampler(env, model.policy)
    tasks = model.sample_tasks(2)
    episodes = sampler.sample(tasks, model.policy.get_flat_actor_params(), 3)
    lengths = episodes.lengths
    # A point-env episode ends at the goal (terminated) or at the horizon of 100 (truncated).
    np.testing.assert_array_equal(episodes.truncated, lengths == 100)
    assert episodes.truncated.any()
    for m, b in zip(*np.nonzero(~episodes.truncated), strict=True):
        assert (episodes.final_obs[m, b] == 0).all()
    for m, b in zip(*np.nonzero(episodes.truncated), strict=True):
        last_obs, action = episodes.obs[m, 99, b], np.clip(episodes.actions[m, 99, b], -1.0, 1.0)
        np.testing.assert_allclose(episodes.final_obs[m, b], last_obs + 0.1 * action, atol=1e-6)


def test_value_net_model_trains_resumes_and_validates(tmp_path):
    kwargs = dict(
        meta_batch_size=2,
        fast_batch_size=3,
        baseline="value_net",
        seed=1,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[16])),
    )
    model = MAML("MlpPolicy", Navigation2DVecEnv(6), **kwargs)
    before = [p.detach().clone() for p in model.policy.value_net.parameters()]
    model.learn(1)
    after = list(model.policy.value_net.parameters())
    assert any(not th.equal(a, b) for a, b in zip(after, before, strict=True))
    model.save(tmp_path / "vf.zip")
    loaded = MAML.load(tmp_path / "vf.zip", env=Navigation2DVecEnv(6))
    assert loaded.baseline == "value_net" and loaded.value_baseline is not None
    for a, b in zip(loaded.policy.state_dict().values(), model.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    saved_state = model.value_baseline.optimizer.state_dict()["state"]
    loaded_state = loaded.value_baseline.optimizer.state_dict()["state"]
    assert saved_state.keys() == loaded_state.keys() and saved_state
    for key in saved_state:
        assert th.equal(saved_state[key]["exp_avg"], loaded_state[key]["exp_avg"])
    with pytest.raises(ValueError, match="baseline"):
        MAML("MlpPolicy", Navigation2DVecEnv(6), baseline="critic")
    with pytest.raises(ValueError, match="vf_learning_rate"):
        MAML("MlpPolicy", Navigation2DVecEnv(6), baseline="value_net", vf_learning_rate=float("inf"))
    with pytest.raises(ValueError, match="vf_batch_size"):
        MAML("MlpPolicy", Navigation2DVecEnv(6), baseline="value_net", vf_batch_size=0)


def test_the_value_net_runs_in_float64():
    model = MAML("MlpPolicy", Navigation2DVecEnv(4), baseline="value_net", seed=0)
    model.policy.double()
    episodes = random_episodes(1, m=2, t=10, b=3, d=2)
    batch = process_episodes(episodes, GAMMA, LAMBDA, True, dtype=th.float64, value_fn=model.value_baseline)
    assert batch.returns.dtype == th.float64 and th.isfinite(batch.returns).all()
    assert np.isfinite(model.value_baseline.fit([batch]))


@pytest.mark.parametrize(("baseline", "valid_baseline"), [("linear", "value_net"), ("value_net", "linear")])
def test_valid_baseline_processes_and_fits_only_its_own_phase(monkeypatch, baseline, valid_baseline):
    """Inner batches get ``baseline``'s advantages, validation batches ``valid_baseline``'s, and the critic
    is fitted on the phase that uses it, nothing else."""
    model = MAML(
        "MlpPolicy",
        Navigation2DVecEnv(6),
        meta_batch_size=2,
        fast_batch_size=3,
        baseline=baseline,
        valid_baseline=valid_baseline,
        seed=0,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[16])),
    )
    episodes = random_episodes(2, m=2, t=12, b=3, d=2)
    settings = (model.gamma, model.gae_lambda, model.normalize_advantages)
    with_critic = process_episodes(episodes, *settings, value_fn=model.value_baseline)
    linear = process_episodes(episodes, *settings)
    inner, valid = model.process_episodes(episodes), model.process_episodes(episodes, valid=True)
    critic_inner = baseline == "value_net"
    expected_inner, expected_valid = (with_critic, linear) if critic_inner else (linear, with_critic)
    th.testing.assert_close(inner.advantages, expected_inner.advantages)
    th.testing.assert_close(valid.advantages, expected_valid.advantages)
    assert not th.allclose(inner.advantages, valid.advantages)

    fitted: list[list] = []
    original_fit = model.value_baseline.fit
    monkeypatch.setattr(model.value_baseline, "fit", lambda b, g=None: fitted.append(b) or original_fit(b, g))
    model.learn(1)
    (batches,) = fitted
    # One batch either way: the inner step's or the validation's, never both phases' steps.
    assert len(batches) == 1 and batches[0].returns is not None
    with pytest.raises(ValueError, match="valid_baseline"):
        MAML("MlpPolicy", Navigation2DVecEnv(6), valid_baseline="critic")
