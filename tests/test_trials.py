"""``TrialWrapper``'s RL² bookkeeping: the features, K inner episodes of one task per trial, a new task per
trial, and the recurrent state ``RecurrentPPO`` carries within a trial and resets between trials."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.vec_env import DummyVecEnv

import carml_envs  # noqa: F401  (registers the ids)
from sb3_maml import TrialWrapper

HORIZON, K = 6, 3
# A car that never moves (zero speed) neither crashes nor arrives: every inner episode runs HORIZON steps.
STILL = np.array([0.0, 0.5], dtype=np.float32)


def _trial_env(**kwargs) -> TrialWrapper:
    env = gym.make("CarmlNavHiddenGoal-v0", horizon=HORIZON, max_episode_steps=HORIZON)
    return TrialWrapper(env, episodes_per_trial=K, **kwargs)


def test_trial_wrapper_passes_gymnasiums_check():
    check_env(_trial_env())


def test_features_are_the_previous_action_reward_and_inner_done_flag():
    env = _trial_env()
    obs, info = env.reset(seed=0)
    assert obs.shape == (135 + 2 + 2,) and info["trial_episode"] == 0
    np.testing.assert_array_equal(obs[135:], [0, 0, 0, 0])
    action = np.array([0.0, 3.0], dtype=np.float32)  # out of range: the feature is the clipped action
    obs, reward, terminated, truncated, info = env.step(action)
    np.testing.assert_allclose(obs[135:], [0.0, 1.0, reward, 0.0], rtol=1e-6)
    assert not (terminated or truncated or info["inner_episode_end"])


def test_a_trial_is_k_episodes_of_one_task_and_the_next_trial_draws_another():
    env = _trial_env()
    env.reset(seed=1)
    task = env.task
    flags, ends = [], []
    for t in range(K * HORIZON):
        obs, _, terminated, truncated, info = env.step(STILL)
        flags.append(obs[-1])
        ends.append(info["inner_episode_end"])
        assert env.unwrapped.get_task() == task  # every inner episode in the trial's task
        assert terminated == (t == K * HORIZON - 1) and not truncated
    assert [i for i, e in enumerate(ends) if e] == [HORIZON - 1, 2 * HORIZON - 1, 3 * HORIZON - 1]
    assert [i for i, f in enumerate(flags) if f] == [HORIZON - 1, 2 * HORIZON - 1, 3 * HORIZON - 1]
    env.reset()
    assert env.task != task and env.unwrapped.get_task() == env.task
    held_out = gym.make("CarmlNav-v0").unwrapped.sample_tasks(1, split="test")[0]
    env.reset(options={"task": held_out})
    assert env.task == held_out


def test_recurrent_ppo_trains_on_trials_and_its_state_spans_a_trial_only():
    venv = DummyVecEnv([_trial_env for _ in range(2)])
    model = RecurrentPPO(
        "MlpLstmPolicy", venv, n_steps=2 * K * HORIZON, batch_size=K * HORIZON, n_epochs=1, seed=0,
        policy_kwargs=dict(lstm_hidden_size=8, net_arch=[8]),
    )  # fmt: skip
    model.learn(2 * 2 * K * HORIZON)
    # RecurrentPPO starts a new hidden state where the VecEnv says an episode starts: only at trials.
    obs = venv.reset()
    state, starts, dones_at = None, np.ones(2, dtype=bool), []
    observations, states, previous = [], [], []
    for t in range(2 * K * HORIZON):
        previous.append(state)
        observations.append(obs)
        _, state = model.predict(obs, state=state, episode_start=starts, deterministic=True)
        states.append(state[0].copy())
        obs, _, dones, _ = venv.step(np.tile(STILL, (2, 1)))
        starts = dones
        if dones[0]:
            dones_at.append(t)
    assert dones_at == [K * HORIZON - 1, 2 * K * HORIZON - 1]
    # The first step of the second inner episode: the carried state differs from a reset one, so the
    # LSTM remembers the first episode; the first step of the next trial starts from a reset state.
    t = HORIZON
    _, reset = model.predict(
        observations[t], state=previous[t], episode_start=np.ones(2, bool), deterministic=True
    )
    assert not np.allclose(reset[0], states[t])
    t = K * HORIZON
    _, reset = model.predict(observations[t], state=None, episode_start=np.ones(2, bool), deterministic=True)
    np.testing.assert_allclose(reset[0], states[t], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="episodes_per_trial"):
        TrialWrapper(gym.make("CarmlNav-v0"), episodes_per_trial=21)
    with pytest.raises(ValueError, match="task API"):
        TrialWrapper(gym.make("Pendulum-v1"))
