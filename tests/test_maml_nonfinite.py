"""Non-finite data neither crashes nor stalls MAML: corrupt episodes are dropped and counted, a task with
no episode left leaves the meta-batch, and non-finite parameters never reach an env."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import VecEnvWrapper
from test_maml_processing import random_episodes

import carml_envs
from carml_tools.log_rows import capture_logs
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML
from sb3_maml.common.sampler import TaskSampler


class Corrupting(VecEnvWrapper):
    """Makes each transition's reward and, independently, its observation NaN with probability ``rate``."""

    def __init__(self, venv, rate: float, seed: int = 0) -> None:
        super().__init__(venv)
        self.rate = rate
        self.rng = np.random.default_rng(seed)
        self.corrupted = 0

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        bad_reward = self.rng.random(len(rewards)) < self.rate
        bad_obs = self.rng.random(len(rewards)) < self.rate
        rewards = np.where(bad_reward, np.nan, rewards).astype(np.float32)
        obs = obs.copy()
        obs[bad_obs, 0] = np.nan
        self.corrupted += int(bad_reward.sum() + bad_obs.sum())
        return obs, rewards, dones, infos


def test_drop_nonfinite_masks_and_zeroes_exactly_the_corrupt_episodes():
    episodes = random_episodes(0)
    lengths = episodes.lengths.copy()
    episodes.rewards[0, 0, 1] = np.nan  # step 0 of episode (0, 1): always a valid step
    episodes.obs[2, lengths[2, 3] - 1, 3, 1] = np.inf  # the last valid step of episode (2, 3)
    t_after = lengths[1, 2]
    if t_after < episodes.rewards.shape[1]:
        episodes.rewards[1, t_after, 2] = np.nan  # after episode (1, 2)'s end: padding, not a drop
    assert episodes.drop_nonfinite() == 2
    expected = np.zeros(lengths.shape, bool)
    expected[0, 1] = expected[2, 3] = True
    np.testing.assert_array_equal(episodes.dropped, expected)
    assert episodes.lengths[0, 1] == 0 and episodes.lengths[2, 3] == 0
    assert (episodes.lengths[~expected] == lengths[~expected]).all()
    assert np.isnan(episodes.success[expected]).all()


def test_non_finite_parameters_never_reach_the_env():
    env = Navigation2DVecEnv(4)
    model = MAML("MlpPolicy", env, meta_batch_size=2, fast_batch_size=2, seed=0)
    params = model.policy.get_flat_actor_params()
    params[3] = float("nan")
    sampler = TaskSampler(env, model.policy)
    with pytest.raises(ValueError, match="non-finite policy parameters"):
        sampler.sample(model.sample_tasks(2), params, 2)


def test_nan_rewards_and_observations_at_2e_3_neither_crash_nor_stall_carmlnav_training():
    venv = carml_envs.CarmlNavVecEnv(20, horizon=60, normalize_obs=True, relative_goal=True)
    env = Corrupting(venv, rate=2e-3, seed=1)
    model = MAML("MlpPolicy", env, meta_batch_size=4, fast_batch_size=5, seed=0, cg_subsample=0.5)
    rows = capture_logs(model)
    theta = model.policy.get_flat_actor_params()
    with pytest.warns(UserWarning, match="non-finite rewards or observations"):
        model.learn(6 * 2 * 20 * 60)  # at least six meta-iterations (real transitions are counted)
    assert len(rows.rows) >= 6 and env.corrupted > 0
    dropped = sum(r["rollout/nonfinite_episodes"] for r in rows.rows)
    assert dropped > 0
    assert sum(r["train/step_accepted"] for r in rows.rows) >= len(rows.rows) - 1  # not stalled
    assert all(np.isfinite(r["rollout/ep_rew_mean"]) for r in rows.rows)
    after = model.policy.get_flat_actor_params()
    assert th.isfinite(after).all() and not th.equal(after, theta)
