"""``TrialVecEnv``, RL² trials on a batched VecEnv: stepped beside ``TrialWrapper`` on single envs with the
same tasks and actions it gives the same observations (features included), rewards and trial ends, the
trial's final observation as ``terminal_observation``, and a new task per trial; and RecurrentPPO trains on
it."""

from __future__ import annotations

import numpy as np
import pytest
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.vec_env import DummyVecEnv

from carml_envs import CarmlNavEnv, CarmlNavVecEnv
from sb3_maml import TrialWrapper
from sb3_maml.rl2.trial_vec_env import TrialVecEnv

KWARGS = {"hide_goal": True, "blocking_prob": 0.0, "horizon": 7, "normalize_obs": True, "relative_goal": True}
N, K, TRIALS = 3, 2, 4


def test_trials_on_a_vec_env_equal_the_trial_wrapper_on_single_envs():
    pool = CarmlNavEnv(**KWARGS).sample_tasks(N * (TRIALS + 1), split="test")
    queues = {i: pool[i::N] for i in range(N)}
    vec = TrialVecEnv(CarmlNavVecEnv(N, **KWARGS), episodes_per_trial=K)
    drawn = {i: 0 for i in range(N)}

    def draw(index: int):
        drawn[index] += 1
        return queues[index][drawn[index] - 1]

    vec.draw_task = draw  # the same task sequence per slot as the single envs below
    singles = [TrialWrapper(CarmlNavEnv(**KWARGS), episodes_per_trial=K) for _ in range(N)]
    trial = [0] * N
    obs = vec.reset()
    for i, env in enumerate(singles):
        o, _ = env.reset(options={"task": queues[i][0]})
        np.testing.assert_array_equal(obs[i], o)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(K * KWARGS["horizon"] * TRIALS - 1):
        actions = rng.uniform(-1, 1, (N, 2)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, terminated, truncated, info = env.step(actions[i])
            assert rewards[i] == np.float32(r) and dones[i] == (terminated or truncated)
            assert infos[i]["inner_episode_end"] == info["inner_episode_end"]
            assert vec.tasks[i] is (queues[i][trial[i] + 1] if dones[i] else env.task)
            if dones[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] is False
                trial[i] += 1
                ends += 1
                o, _ = env.reset(options={"task": queues[i][trial[i]]})
            else:
                assert "terminal_observation" not in infos[i]
            np.testing.assert_array_equal(obs[i], o)
    assert ends >= N * (TRIALS - 1)  # several trials ended in every slot, each after K inner episodes


def test_a_trial_is_k_inner_episodes_of_one_task_and_the_next_trial_draws_a_new_one():
    vec = TrialVecEnv(CarmlNavVecEnv(2, **KWARGS), episodes_per_trial=3)
    vec.reset()
    first = list(vec.tasks)
    inner, trial_ends = np.zeros(2, int), []
    for _ in range(3 * KWARGS["horizon"] * 2):
        _, _, dones, infos = vec.step(np.zeros((2, 2), np.float32))  # standing still: every episode times out
        inner += [info["inner_episode_end"] for info in infos]
        trial_ends += [(i, int(inner[i])) for i in np.flatnonzero(dones)]
    assert trial_ends == [(0, 3), (1, 3), (0, 6), (1, 6)]  # a done after every 3rd inner episode, no other
    assert all(a is not b for a, b in zip(first, vec.tasks, strict=True))


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="episodes_per_trial"):
        TrialVecEnv(CarmlNavVecEnv(1), episodes_per_trial=0)
    with pytest.raises(ValueError, match="task API"):
        TrialVecEnv(DummyVecEnv([lambda: __import__("gymnasium").make("Pendulum-v1")]))


def test_recurrent_ppo_trains_on_batched_trials_and_the_model_acts_on_the_trial_wrapper():
    vec = TrialVecEnv(CarmlNavVecEnv(4, **KWARGS), episodes_per_trial=K)
    model = RecurrentPPO("MlpLstmPolicy", vec, n_steps=16, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    env = TrialWrapper(CarmlNavEnv(**KWARGS), episodes_per_trial=K)
    obs, _ = env.reset(seed=1)
    action, state = model.predict(obs, episode_start=np.ones(1, bool))
    assert action.shape == (2,) and state is not None
