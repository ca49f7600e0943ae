"""PEARL: the encoder's maths against closed forms, its buffers and collection, test-time adaptation from
fresh episodes only, save/load and exact resume, seeding, and the errors bad input gets."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import PEARL, evaluate_adaptation
from sb3_maml.pearl.adaptation import LatentSampler
from sb3_maml.pearl.buffers import TaskReplayBuffers
from sb3_maml.pearl.encoder import ContextEncoder, kl_to_unit_prior, product_of_gaussians

TINY = dict(
    n_train_tasks=4, n_initial_steps=50, n_steps_prior=60, n_extra_rl_steps_posterior=60, gradient_steps=3,
    batch_size=16, embedding_batch_size=8, meta_batch_size=3, n_tasks_sample=2, buffer_size=2000,
    policy_kwargs=dict(net_arch=[16, 16], encoder_arch=[16]),
)  # fmt: skip


def make(seed: int = 0, **kwargs: object) -> PEARL:
    return PEARL("MlpPolicy", Navigation2DVecEnv(2), seed=seed, **{**TINY, **kwargs})  # type: ignore[arg-type]


def flat_params(model: PEARL) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


def test_product_of_two_gaussians_matches_the_closed_form() -> None:
    mu = th.tensor([[1.0, -2.0], [3.0, 0.5]], dtype=th.float64)  # [N=2, d=2]
    var = th.tensor([[0.5, 2.0], [1.5, 0.25]], dtype=th.float64)
    mu_p, var_p = product_of_gaussians(mu, var)
    # N(a, s) N(b, t) is proportional to N((a t + b s) / (s + t), s t / (s + t))
    s, t = var[0], var[1]
    th.testing.assert_close(var_p, s * t / (s + t))
    th.testing.assert_close(mu_p, (mu[0] * t + mu[1] * s) / (s + t))


def test_kl_to_the_unit_prior_matches_torch_distributions() -> None:
    mu = th.tensor([0.3, -1.2, 2.0], dtype=th.float64)
    var = th.tensor([0.2, 1.0, 3.0], dtype=th.float64)
    q = th.distributions.Normal(mu, var.sqrt())
    p = th.distributions.Normal(th.zeros(3, dtype=th.float64), th.ones(3, dtype=th.float64))
    th.testing.assert_close(kl_to_unit_prior(mu, var), th.distributions.kl_divergence(q, p).sum())


def test_the_posterior_ignores_the_order_of_transitions_and_narrows_as_context_grows() -> None:
    th.manual_seed(0)
    encoder = ContextEncoder(context_dim=7, latent_dim=3, net_arch=[16, 16]).double()
    context = th.randn(2, 20, 7, dtype=th.float64)  # two tasks, 20 transitions each
    mu, var = encoder.posterior(context)
    shuffled = context[:, th.randperm(20)]
    mu_s, var_s = encoder.posterior(shuffled)
    th.testing.assert_close(mu_s, mu)
    th.testing.assert_close(var_s, var)
    _, var_few = encoder.posterior(context[:, :5])
    assert (var < var_few).all()  # every added factor adds precision
    with pytest.raises(ValueError, match="at least one transition"):
        encoder.posterior(context[:, :0])


def test_task_buffers_sample_within_each_task_and_round_trip_through_pickle() -> None:
    buffers = TaskReplayBuffers(n_tasks=3, capacity=5, obs_dim=2, act_dim=1)
    for task in range(3):
        n = 7 if task == 1 else 2  # task 1 wraps around its capacity
        obs = np.full((n, 2), task, np.float32) + np.arange(n, dtype=np.float32)[:, None]
        buffers.add(task, observations=obs, actions=np.zeros((n, 1)), rewards=np.arange(n),
                    next_observations=obs + 1, dones=np.zeros(n))  # fmt: skip
    assert buffers.sizes.tolist() == [2, 5, 2]
    np.random.seed(0)
    batch = buffers.sample(np.array([0, 1, 2]), 50)
    rewards = batch.rewards[..., 0].numpy()
    assert set(rewards[0]) <= {0, 1} and set(rewards[1]) == {2, 3, 4, 5, 6} and set(rewards[2]) <= {0, 1}
    th.testing.assert_close(batch.next_observations, batch.observations + 1)
    restored = pickle.loads(pickle.dumps(buffers))
    for name, array in buffers.arrays.items():
        np.testing.assert_array_equal(restored.arrays[name], array)
    buffers.clear(0)
    with pytest.raises(ValueError, match="empty buffers of tasks \\[0\\]"):
        buffers.sample(np.array([0, 1]), 1)


def test_collected_transitions_chain_and_end_in_the_final_observation() -> None:
    model = make()
    sampler = LatentSampler(model.env, model.policy)  # type: ignore[arg-type]
    tasks = model.env.env_method("sample_tasks", 2, split="train", indices=[0])[0]
    episodes = sampler.sample(tasks, th.zeros(2, model.latent_dim), 1)
    for m in range(2):
        rows = sampler.transitions(episodes, m, 0)
        n = int(episodes.lengths[m, 0])
        np.testing.assert_array_equal(rows["next_observations"][:-1], rows["observations"][1:])
        assert np.abs(rows["next_observations"][-1]).sum() > 0  # the terminal observation, kept
        assert (
            rows["dones"][-1] == (0.0 if episodes.truncated[m, 0] else 1.0) and not rows["dones"][:-1].any()
        )
        assert len(rows["rewards"]) == n and (np.abs(rows["actions"]) <= 1).all()


def test_streamed_episodes_meet_each_tasks_quota_with_a_fresh_z_each() -> None:
    model = make()
    sampler = LatentSampler(model.env, model.policy)  # type: ignore[arg-type]
    tasks = model.env.env_method("sample_tasks", 2, split="train", indices=[0])[0]
    asked: list[tuple[int, int]] = []
    seen: list[tuple[int, int]] = []

    def next_z(i: int, episode: int) -> th.Tensor:
        asked.append((i, episode))
        return th.full((model.latent_dim,), float(i))

    out = sampler.stream(tasks, 150, next_z, lambda i, rows: seen.append((i, len(rows["rewards"]))))
    for i in range(2):
        lengths = [n for j, n in seen if j == i]
        assert sum(lengths) >= 150 and sum(lengths[:-1]) < 150  # whole episodes, the last crossing the quota
        assert [e for j, e in asked if j == i] == list(
            range(len(lengths))
        )  # one z per episode, asked at its start
        for rows in out.rows[i]:
            np.testing.assert_array_equal(rows["next_observations"][:-1], rows["observations"][1:])
            np.testing.assert_array_equal(rows["observations"][0], np.zeros(2, np.float32))  # a fresh episode
    assert len(out.returns) == len(seen)


def test_z_enters_the_actor_and_both_critics() -> None:
    model = make()
    obs = th.randn(4, 2)
    z1, z2 = th.zeros(4, model.latent_dim), th.ones(4, model.latent_dim)
    a1 = model.actor(th.cat([obs, z1], 1), deterministic=True)
    a2 = model.actor(th.cat([obs, z2], 1), deterministic=True)
    assert not th.allclose(a1, a2)
    for q1, q2 in zip(
        model.critic(th.cat([obs, z1], 1), a1), model.critic(th.cat([obs, z2], 1), a1), strict=True
    ):
        assert not th.allclose(q1, q2)


def test_context_obs_cuts_what_the_encoder_reads_and_survives_save_and_load(tmp_path) -> None:
    from sb3_maml.pearl.adaptation import context_rows
    from sb3_maml.pearl.buffers import TaskSamples

    model = make(context_obs=[1])  # the point's y alone, in s and in s'
    assert model.policy.context_dim == 1 + 2 + 1 + 1  # s[1], a, r, s'[1]
    assert model.policy.encoder.net[0].in_features == model.policy.context_dim
    rows = {"observations": th.randn(2, 6, 2), "actions": th.randn(2, 6, 2), "rewards": th.randn(2, 6, 1),
            "next_observations": th.randn(2, 6, 2), "dones": th.zeros(2, 6, 1)}  # fmt: skip
    batch = TaskSamples(**rows)
    posterior = model.policy.encoder.posterior(context_rows(batch, True, model.context_obs))
    for field in ("observations", "next_observations"):
        for column, expected in ((0, False), (1, True)):  # only the kept entry moves the posterior
            moved = {**rows, field: rows[field].clone()}
            moved[field][..., column] += 1.0
            other = model.policy.encoder.posterior(
                context_rows(TaskSamples(**moved), True, model.context_obs)
            )
            assert (not th.allclose(other[0], posterior[0])) is expected, (field, column)
    model.learn(800)  # collection, training and the posterior of the buffers on the cut context
    model.save(tmp_path / "model.zip")
    loaded = PEARL.load(tmp_path / "model.zip", env=Navigation2DVecEnv(2))
    assert loaded.context_obs == loaded.policy.context_obs == [1]
    env = Navigation2DVecEnv(1)
    env.env_method("reset_task", {"goal": np.array([0.3, -0.2])})
    th.manual_seed(0)
    adapted = loaded.adapt(env, n_episodes=1)
    th.manual_seed(0)
    th.testing.assert_close(model.adapt(env, n_episodes=1).mu, adapted.mu, rtol=0, atol=0)


def test_the_reward_decoder_reads_z_trains_the_encoder_and_survives_save_and_load(tmp_path) -> None:
    from stable_baselines3.common.logger import Logger

    from sb3_maml.pearl.decoder import RewardDecoder

    assert make().policy.reward_decoder is None  # the paper's PEARL: no decoder
    kwargs = dict(net_arch=[16, 16], encoder_arch=[16], decoder_arch=[8])
    model = make(reward_decoder_coef=1.0, policy_kwargs=kwargs)
    decoder = model.policy.reward_decoder
    assert isinstance(decoder, RewardDecoder) and decoder.net[0].in_features == 2 + 2 + 2 + model.latent_dim
    obs, actions, next_obs = th.randn(5, 2), th.randn(5, 2), th.randn(5, 2)
    r0 = decoder(obs, actions, next_obs, th.zeros(5, model.latent_dim))
    assert r0.shape == (5, 1)
    assert not th.allclose(r0, decoder(obs, actions, next_obs, th.ones(5, model.latent_dim)))
    model.learn(400)  # the initial steps and one iteration
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffers.pkl")

    def one_step(coef: float) -> tuple[PEARL, th.Tensor, th.Tensor]:
        """One gradient step from the saved state with the decoder's weight ``coef``."""
        run = PEARL.load(tmp_path / "model.zip", env=Navigation2DVecEnv(2))
        run.load_replay_buffer(tmp_path / "buffers.pkl")
        run.reward_decoder_coef = coef
        run.set_logger(Logger(folder=None, output_formats=[]))
        th.manual_seed(1)
        np.random.seed(1)
        run.train(1, 16)
        decoder = run.policy.reward_decoder
        assert decoder is not None
        flat = lambda m: th.cat([p.detach().flatten() for p in m.parameters()])  # noqa: E731
        return run, flat(run.policy.encoder), flat(decoder)

    loaded = PEARL.load(tmp_path / "model.zip", env=Navigation2DVecEnv(2))
    assert loaded.reward_decoder_coef == 1.0 and loaded.policy.decoder_arch == [8]
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    saved_decoder = th.cat([p.flatten() for p in loaded.policy.reward_decoder.parameters()])  # type: ignore[union-attr]
    _, encoder_off, decoder_off = one_step(0.0)
    run, encoder_on, decoder_on = one_step(1.0)
    assert th.equal(decoder_off, saved_decoder)  # weight 0: the decoder is not trained
    assert not th.equal(decoder_on, saved_decoder)
    assert not th.allclose(encoder_on, encoder_off)  # its error reaches the encoder through z
    assert run.logger.name_to_value["train/reward_decoder_loss"] > 0


class CountingNav(Navigation2DVecEnv):
    """Counts the transitions stepped in it."""

    steps = 0

    def step_wait(self):  # type: ignore[no-untyped-def]
        self.steps += self.num_envs
        return super().step_wait()


def test_adapt_reads_fresh_episodes_of_the_given_env_and_never_the_training_buffers() -> None:
    model = make()
    model.learn(400)
    before = {name: array.copy() for name, array in model.replay_buffer.arrays.items()}
    sizes, context_sizes = model.replay_buffer.sizes.copy(), model.context_buffer.sizes.copy()
    env = CountingNav(1)
    env.env_method("reset_task", {"goal": np.array([0.3, -0.2])})
    adapted = model.adapt(env, n_episodes=2)
    assert 2 <= env.steps <= 2 * 100  # two episodes of at most the horizon
    np.testing.assert_array_equal(model.replay_buffer.sizes, sizes)
    np.testing.assert_array_equal(model.context_buffer.sizes, context_sizes)
    for name, array in before.items():
        np.testing.assert_array_equal(model.replay_buffer.arrays[name], array)
    assert (adapted.var < 1).all()  # a posterior, not the prior
    prior = model.adapt(env, n_episodes=0)
    th.testing.assert_close(prior.mu, th.zeros(model.latent_dim))
    action, _ = adapted.predict(np.zeros(2, np.float32), deterministic=True)
    assert action.shape == (2,) and (np.abs(action) <= 1).all()


def test_evaluate_adaptation_scores_context_episodes() -> None:
    model = make()
    model.learn(400)
    tasks = model.env.env_method("sample_tasks", 3, split="test", indices=[0])[0]
    results = evaluate_adaptation(model, tasks, num_steps=(0, 2), n_episodes=2)
    assert set(results) == {0, 2} and all(r["n_episodes"] == 6 for r in results.values())
    with pytest.raises(ValueError, match="fast_lr does not apply"):
        evaluate_adaptation(model, tasks, num_steps=(0, 1), fast_lr=0.1)


def test_same_seed_same_training() -> None:
    a, b = make(seed=3), make(seed=3)
    a.learn(900)
    b.learn(900)
    assert a.num_timesteps == b.num_timesteps
    th.testing.assert_close(flat_params(a), flat_params(b), rtol=0, atol=0)
    c = make(seed=4)
    c.learn(900)
    assert not th.equal(flat_params(a), flat_params(c))


def test_resume_from_a_zip_and_its_replay_buffers_continues_exactly(tmp_path) -> None:
    straight = make(seed=1)
    straight.learn(1700)
    first = make(seed=1)
    first.learn(900)
    assert 0 < first._iterations < straight._iterations
    first.save(tmp_path / "model.zip")
    first.save_replay_buffer(tmp_path / "buffers.pkl")
    resumed = PEARL.load(tmp_path / "model.zip", env=Navigation2DVecEnv(2))
    resumed.load_replay_buffer(tmp_path / "buffers.pkl")
    resumed.learn(1700 - resumed.num_timesteps, reset_num_timesteps=False)
    assert resumed._iterations == straight._iterations and resumed.num_timesteps == straight.num_timesteps
    th.testing.assert_close(flat_params(resumed), flat_params(straight), rtol=0, atol=0)


def test_a_zip_without_its_buffers_continues_after_refilling_them(tmp_path) -> None:
    model = make(seed=1)
    model.learn(900)
    model.save(tmp_path / "model.zip")
    resumed = PEARL.load(tmp_path / "model.zip", env=Navigation2DVecEnv(2))
    assert (resumed.replay_buffer.sizes == 0).all()
    at_load = resumed.num_timesteps
    resumed.learn(500, reset_num_timesteps=False)  # the refill (about 400 steps), then one iteration
    refill = 4 * 100  # n_initial_steps=50 on each of 4 tasks: one 100-step episode each
    assert resumed.num_timesteps - at_load >= refill and (resumed.replay_buffer.sizes > 0).all()
    assert resumed._iterations == model._iterations + 1


def test_callbacks_see_every_step_checkpoint_between_iterations_and_can_stop(tmp_path) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_maml import MetaCheckpointCallback

    class StopAt(BaseCallback):
        def __init__(self, limit: int) -> None:
            super().__init__()
            self.limit, self.calls = limit, 0

        def _on_step(self) -> bool:
            self.calls += 1
            return self.num_timesteps < self.limit

    model = make(tensorboard_log=str(tmp_path / "tb"))
    checkpoints = MetaCheckpointCallback(save_freq=200, save_path=str(tmp_path / "ckpt"))
    stop = StopAt(1000)
    model.learn(5000, callback=[checkpoints, stop])
    assert 1000 <= model.num_timesteps < 1100 and stop.calls > 0
    saved = sorted(int(p.stem.split("_")[2]) for p in (tmp_path / "ckpt").glob("rl_model_*_steps.zip"))
    assert saved and all(n % 400 == 0 for n in saved)  # iteration boundaries: 400 initial + 400 per iteration
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))


@pytest.mark.parametrize(
    ("env", "kwargs", "error", "match"),
    [
        (lambda: gym.make("Pendulum-v1"), {}, ValueError, "task API"),
        (lambda: gym.make("CartPole-v1"), {}, TypeError, "Box"),
        (lambda: Navigation2DVecEnv(1), {"latent_dim": 0}, ValueError, "latent_dim"),
        (lambda: Navigation2DVecEnv(1), {"kl_lambda": -1.0}, ValueError, "kl_lambda"),
        (lambda: Navigation2DVecEnv(1), {"reward_decoder_coef": -1.0}, ValueError, "reward_decoder_coef"),
        (
            lambda: Navigation2DVecEnv(1),
            {"policy_kwargs": {"decoder_arch": [8]}},
            ValueError,
            "reward_decoder_coef > 0",
        ),
        (
            lambda: Navigation2DVecEnv(1),
            {"policy_kwargs": {"reward_decoder": True}},
            ValueError,
            "reward_decoder_coef, not",
        ),
        (lambda: Navigation2DVecEnv(1), {"context_obs": []}, ValueError, "context_obs"),
        (lambda: Navigation2DVecEnv(1), {"context_obs": [2]}, ValueError, r"indices in \[0, 2\)"),
        (lambda: Navigation2DVecEnv(1), {"context_obs": [0, 0]}, ValueError, "distinct"),
        (lambda: Navigation2DVecEnv(1), {"context_obs": [True]}, ValueError, "context_obs"),
        (lambda: Navigation2DVecEnv(1), {"context_obs": "0"}, ValueError, "context_obs"),
        (lambda: Navigation2DVecEnv(1), {"context_obs": 1}, ValueError, "context_obs"),
        (
            lambda: Navigation2DVecEnv(1),
            {"policy_kwargs": {"latent_dim": 3}},
            ValueError,
            "pass latent_dim to PEARL",
        ),
    ],
)
def test_bad_arguments_get_clear_errors(env, kwargs, error, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(error, match=match):
        PEARL("MlpPolicy", env(), **kwargs)


def test_bad_files_get_clear_errors(tmp_path) -> None:
    model = make()
    model.learn(200)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffers.pkl")
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes((tmp_path / "model.zip").read_bytes()[:300])
    with pytest.raises(ValueError, match="truncated.zip"):
        PEARL.load(truncated)
    (tmp_path / "cut.pkl").write_bytes((tmp_path / "buffers.pkl").read_bytes()[:100])
    with pytest.raises(ValueError, match="cut.pkl"):
        model.load_replay_buffer(tmp_path / "cut.pkl")
    with open(tmp_path / "foreign.pkl", "wb") as f:
        pickle.dump({"something": 1}, f)
    with pytest.raises(ValueError, match="not a PEARL replay buffer"):
        model.load_replay_buffer(tmp_path / "foreign.pkl")
    from sb3_maml import MAML

    MAML("MlpPolicy", Navigation2DVecEnv(4), meta_batch_size=2, fast_batch_size=2).save(tmp_path / "maml.zip")
    with pytest.raises(ValueError, match="not a PEARL zip"):
        PEARL.load(tmp_path / "maml.zip")


@pytest.mark.skipif(not th.cuda.is_available(), reason="no CUDA device")
def test_trains_and_adapts_on_cuda() -> None:
    model = make(device="cuda")
    model.learn(300)
    assert next(model.policy.parameters()).is_cuda
    adapted = model.adapt({"goal": np.array([0.1, 0.1])}, n_episodes=1)
    assert adapted.predict(np.zeros(2, np.float32))[0].shape == (2,)
