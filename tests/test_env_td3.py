"""SB3's stock TD3 trains on CarmlNav-v0 (the paper's baseline) with the paper's reward kwargs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import TD3


@pytest.fixture
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.slow
@pytest.mark.parametrize(
    "kwargs",
    [{}, {"reward": "r1", "goal_bonus": 200, "critical_radius": 1.0, "safety_radius": 2.0}],
    ids=["default", "exp2"],
)
def test_td3_trains_a_few_thousand_steps(kwargs, one_thread):
    env = gym.make("CarmlNav-v0", **kwargs)
    model = TD3(
        "MlpPolicy",
        env,
        learning_starts=1500,
        buffer_size=5000,
        batch_size=64,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [64, 64]},
    )
    model.learn(2500)
    assert model.num_timesteps == 2500 and model.replay_buffer.size() == 2500
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
