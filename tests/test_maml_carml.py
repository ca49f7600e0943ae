"""MAML on CarmlNav-v0: the id builds one CarmlNavVecEnv for the whole meta-batch, and a meta-iteration,
adaptation and its evaluation run end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import VecMonitor

import carml_envs
from sb3_maml import MAML, evaluate_adaptation
from sb3_maml.common.sampler import TaskSampler


def test_carmlnav_meta_iteration_and_adaptation_smoke():
    model = MAML(
        "MlpPolicy", "CarmlNav-v0", meta_batch_size=2, fast_batch_size=3, seed=0,
        policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[])),
    )  # fmt: skip
    assert isinstance(model.env, carml_envs.CarmlNavVecEnv) and model.env.num_envs == 6
    params = model.policy.get_flat_actor_params()
    model.learn(1)
    assert 0 < model.num_timesteps <= 2 * 6 * model.env.config.horizon  # real transitions of one iteration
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


def test_seeded_carmlnav_models_sample_the_same_tasks_before_learning():
    def tasks(seed: int):
        return MAML("MlpPolicy", "CarmlNav-v0", meta_batch_size=1, fast_batch_size=1, seed=seed).sample_tasks(
            3
        )

    assert tasks(0) == tasks(0)
    assert tasks(0) != tasks(1)


def test_adapt_refuses_a_carmlnav_env_without_a_task_and_uses_the_env_horizon():
    from sb3_maml.common.sampler import episode_step_limit

    model = MAML("MlpPolicy", "CarmlNav-v0", meta_batch_size=1, fast_batch_size=1, seed=0)
    assert episode_step_limit(model.env) == model.env.config.horizon
    with pytest.raises(ValueError, match="no task set"):
        model.adapt(carml_envs.CarmlNavEnv())


def sample_counting(wrapped: bool):
    """One sampling of 2 tasks x 3 episodes: the episodes, the transitions the sampler counted and the
    env rows the batch actually stepped."""
    venv = carml_envs.CarmlNavVecEnv(6, horizon=150)
    env = VecMonitor(venv) if wrapped else venv
    model = MAML("MlpPolicy", env, meta_batch_size=2, fast_batch_size=3, seed=4)
    tasks = model.sample_tasks(2)
    stepped, counted = [], []
    step_subset, step_wait = venv.step_subset, venv.step_wait  # the env's two public ways to step

    def counted_subset(indices, actions):
        stepped.append(len(indices))
        return step_subset(indices, actions)

    def counted_whole():
        stepped.append(venv.num_envs)
        return step_wait()

    venv.step_subset, venv.step_wait = counted_subset, counted_whole
    th.manual_seed(0)
    sampler = TaskSampler(env, model.policy)
    episodes = sampler.sample(tasks, model.policy.get_flat_actor_params(), 3, lambda n, _: counted.append(n))
    return episodes, sum(counted), sum(stepped)


def test_the_sampler_steps_only_running_episodes_and_counts_real_transitions():
    """``CarmlNavVecEnv.step_subset`` steps only the slots whose episode runs; the same env under a wrapper
    (which hides ``step_subset``) is stepped whole. Both give the same episodes, and the counted
    transitions are exactly the episodes' steps."""
    (direct, direct_count, direct_steps), (whole, whole_count, whole_steps) = (
        sample_counting(False),
        sample_counting(True),
    )
    assert len(np.unique(direct.lengths)) > 1  # episodes of different lengths: some slots finished early
    valid = direct.mask > 0  # past an episode's end the slots hold different (discarded) data
    np.testing.assert_array_equal(direct.mask, whole.mask)
    for name in ("obs", "actions"):
        np.testing.assert_array_equal(getattr(direct, name)[valid], getattr(whole, name)[valid])
    for name in ("rewards", "success", "collision", "truncated", "final_obs"):
        np.testing.assert_array_equal(getattr(direct, name), getattr(whole, name))
    assert direct_count == whole_count == direct.lengths.sum()
    assert direct_steps == direct.lengths.sum() < whole_steps  # subset stepping did no filler steps


def test_gym_makes_time_limit_bounds_the_batched_horizon():
    short = MAML(
        "MlpPolicy", "CarmlNav-v0", meta_batch_size=1, fast_batch_size=2, env_kwargs={"max_episode_steps": 50}
    )
    assert short.env.config.horizon == 50
    longer = MAML(
        "MlpPolicy", "CarmlNav-v0", meta_batch_size=1, fast_batch_size=2, env_kwargs={"horizon": 500}
    )
    assert longer.env.config.horizon == 300  # the registration's max_episode_steps, as gym.make would cut it
