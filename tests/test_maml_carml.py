"""MAML on CarmlNav-v0: the id builds one CarmlNavVecEnv for the whole meta-batch, and a meta-iteration,
adaptation and its evaluation run end to end."""

from __future__ import annotations

import numpy as np
import torch as th

import carml_envs
from sb3_maml import MAML, evaluate_adaptation


def test_carmlnav_meta_iteration_and_adaptation_smoke():
    model = MAML(
        "MlpPolicy", "CarmlNav-v0", meta_batch_size=2, fast_batch_size=3, seed=0,
        policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[])),
    )  # fmt: skip
    assert isinstance(model.env, carml_envs.CarmlNavVecEnv) and model.env.num_envs == 6
    params = model.policy.get_flat_actor_params()
    model.learn(1)
    assert model.num_timesteps > 0 and model.num_timesteps % 6 == 0
    assert not th.equal(model.policy.get_flat_actor_params(), params)
    tasks = model.env.env_method("sample_tasks", 2, "test", indices=[0])[0]
    result = evaluate_adaptation(model, tasks, num_steps=(0, 1), n_episodes=3)
    for row in result.values():
        assert np.isfinite(row["mean_return"])
        assert 0 <= row["success_rate"] <= 1 and 0 <= row["collision_rate"] <= 1
    obs = model.env.reset()
    action = model.adapt(tasks[0]).predict(obs[0], deterministic=True)[0]
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)


def test_module_qualified_id_builds_the_batched_env():
    model = MAML("MlpPolicy", "carml_envs:CarmlNav-v0", meta_batch_size=3, fast_batch_size=2)
    assert isinstance(model.env, carml_envs.CarmlNavVecEnv) and model.env.num_envs == 6
