"""``meta_rl_envs``: Navigation2D-v0 registered with the task API and its batched VecEnv."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import meta_rl_envs  # noqa: F401  (registers Navigation2D-v0)
from meta_rl_envs.navigation import Navigation2DEnv, Navigation2DVecEnv


def test_navigation2d_is_a_registered_gymnasium_env_with_a_train_and_a_test_split():
    env = gym.make("Navigation2D-v0")
    assert env.spec.max_episode_steps == 100
    check_env(env.unwrapped)
    env.reset(seed=0)
    train = env.unwrapped.sample_tasks(5)
    env.reset(seed=0)
    test = env.unwrapped.sample_tasks(5, split="test")
    assert all(np.all(np.abs(t["goal"]) <= 0.5) for t in train + test)
    assert not np.allclose([t["goal"] for t in train], [t["goal"] for t in test])  # another stream
    with pytest.raises(ValueError, match="unknown split"):
        env.unwrapped.sample_tasks(2, split="val")
    env.unwrapped.reset_task(test[0])
    assert env.unwrapped.get_task() is test[0]


def test_the_vec_env_offers_the_split_too():
    venv = Navigation2DVecEnv(3)
    venv.seed(1)
    venv.reset()
    (tasks,) = venv.env_method("sample_tasks", 4, "test", indices=[0])
    assert len(tasks) == 4


@pytest.mark.slow
def test_an_id_gets_the_batched_vec_env_in_a_fresh_process_through_the_entry_point():
    code = (
        "from sb3_maml import MAML; "
        "m = MAML('MlpPolicy', 'Navigation2D-v0', meta_batch_size=3, fast_batch_size=4); "
        "print(type(m.env).__name__, m.env.num_envs); m.learn(n_meta_iterations=1)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["Navigation2DVecEnv", "12"]
    assert Navigation2DEnv.sb3_vec_env_cls is not None
