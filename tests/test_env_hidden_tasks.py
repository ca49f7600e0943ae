"""The hidden-task families of CarmlNav: ``CarmlNavHiddenGoal-v0`` (the goal is not observed) and
``CarmlNavDynamics-v0`` (each task drives a car with hidden steering and speed parameters), their oracle
(``observe_task=True``), the task API and the vector-env contract."""

from __future__ import annotations

import dataclasses
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from vec_equality import seeded_alike, step_alongside

import carml_envs
from carml_envs import CarmlNavEnv, NavConfig, VehicleDynamics, make_task
from carml_envs.vehicle import bicycle_step

FAMILIES = ["CarmlNavHiddenGoal-v0", "CarmlNavDynamics-v0"]
GOAL = slice(132, 135)


def _family_kwargs(env_id: str, **extra) -> dict:
    return {**carml_envs.FAMILIES[env_id], **extra}


@pytest.mark.parametrize("env_id", FAMILIES)
@pytest.mark.parametrize("observe_task", [False, True])
def test_registered_families_pass_gymnasiums_and_sb3s_checks(env_id, observe_task):
    env = gym.make(env_id, observe_task=observe_task)
    check_env(env.unwrapped)
    sb3_check_env(env.unwrapped)
    assert env.spec.max_episode_steps == 300
    assert env.observation_space.shape == (138 if observe_task else 135,)
    assert env.unwrapped.sb3_vec_env_cls is CarmlNavEnv.sb3_vec_env_cls  # sb3_maml batches the ids


def test_a_hidden_goal_is_not_observed_but_rewards_still_depend_on_it():
    env = CarmlNavEnv(hide_goal=True)
    env.reset(seed=0)
    task = env.sample_tasks(1)[0]
    moved = dataclasses.replace(task, goal=(task.start[0] + 0.5, task.start[1], 0.3))
    carml_envs.check_task(moved, env.config)
    observations, rewards = [], []
    for t in (task, moved):
        obs, _ = env.reset(options={"task": t})
        observations.append(obs)
        rewards.append(env.step(np.array([0.5, 0.0]))[1])
    np.testing.assert_array_equal(observations[0], observations[1])  # two goals, one observation
    assert np.all(observations[0][GOAL] == 0.0)
    assert rewards[0] != rewards[1]  # experience reveals the goal
    oracle = CarmlNavEnv(hide_goal=True, observe_task=True)
    obs, _ = oracle.reset(seed=0, options={"task": moved})
    np.testing.assert_allclose(obs[135:], moved.goal, atol=1e-6)
    assert np.all(obs[GOAL] == 0.0)


def test_hidden_dynamics_give_one_observation_at_reset_and_different_ones_after_the_same_action():
    env = CarmlNavEnv(random_dynamics=True)
    env.reset(seed=3)
    task = env.sample_tasks(1)[0]
    reversed_car = dataclasses.replace(task, dynamics=VehicleDynamics(0.1, -0.8, 0.6))
    first, after = [], []
    for t in (task, reversed_car):
        obs, _ = env.reset(options={"task": t})
        first.append(obs)
        after.append(env.step(np.array([1.0, 0.5]))[0])
    np.testing.assert_array_equal(first[0], first[1])
    assert not np.array_equal(after[0], after[1])
    # The vehicle model applies them: the reversed linkage turns right when told left, at 0.6 speed.
    cfg = env.config
    pose = np.array([task.start])
    steer = np.clip(0.5 * cfg.max_steer * -0.8 + 0.1, -cfg.max_steer, cfg.max_steer)
    expected = bicycle_step(pose, np.array([0.6 * cfg.max_speed]), np.array([steer]), cfg.dt, cfg.wheelbase)
    np.testing.assert_allclose(after[1][129:132], expected[0], atol=1e-5)
    oracle = CarmlNavEnv(random_dynamics=True, observe_task=True)
    obs, _ = oracle.reset(options={"task": reversed_car})
    np.testing.assert_allclose(obs[135:], [0.1, -0.8, 0.6], atol=1e-6)


def test_dynamics_are_drawn_from_the_documented_ranges_and_keep_the_layouts():
    config = NavConfig(random_dynamics=True)
    nominal = NavConfig()
    tasks = [make_task(seed, config) for seed in range(200)]
    d = np.array([t.dynamics.as_array() for t in tasks])
    assert np.all((d[:, 0] >= -0.15) & (d[:, 0] <= 0.15))
    assert np.all((np.abs(d[:, 1]) >= 0.5) & (np.abs(d[:, 1]) <= 1.0))
    assert 0.4 < np.mean(d[:, 1] < 0) < 0.6  # steer_flip_prob 0.5
    assert np.all((d[:, 2] >= 0.5) & (d[:, 2] <= 1.0))
    for seed in (0, 7):  # layout, start and goal: those of CarmlNav-v0
        task, plain = make_task(seed, config), make_task(seed, nominal)
        assert (task.obstacles, task.start, task.goal) == (plain.obstacles, plain.start, plain.goal)
        assert plain.dynamics == VehicleDynamics()


@pytest.mark.parametrize("env_id", FAMILIES)
def test_family_tasks_are_seeded_picklable_and_their_splits_disjoint(env_id):
    env = gym.make(env_id)
    env.reset(seed=5)
    train = env.unwrapped.sample_tasks(5, split="train")
    test = env.unwrapped.sample_tasks(5, split="test")
    env.reset(seed=5)
    assert env.unwrapped.sample_tasks(5, split="train") == train
    assert {t.seed for t in train}.isdisjoint({t.seed for t in test})
    for task in train:
        assert pickle.loads(pickle.dumps(task)) == task
        with pytest.raises(dataclasses.FrozenInstanceError):
            task.dynamics = VehicleDynamics()  # type: ignore[misc]
    env.unwrapped.reset_task(test[0])
    env.reset()
    assert env.unwrapped.get_task() == test[0]


@pytest.mark.parametrize("env_id", FAMILIES)
def test_family_vec_env_equals_single_envs(env_id):
    n, seed = 4, 21
    kwargs = _family_kwargs(env_id, horizon=30, observe_task=True)
    vec, singles = seeded_alike(n, seed, **kwargs)
    tasks = vec.sample_tasks(n)
    for i, env in enumerate(singles):
        vec.env_method("reset_task", tasks[i], indices=[i])
        env.reset_task(tasks[i])
    obs = vec.reset()
    np.testing.assert_array_equal(obs, np.stack([env.reset()[0] for env in singles]))
    assert step_alongside(vec, singles, 40, np.random.default_rng(1)) > 0


def test_bad_family_settings_raise_errors_naming_them():
    with pytest.raises(ValueError, match="nothing is hidden"):
        NavConfig(observe_task=True)
    with pytest.raises(ValueError, match="speed_gain_range"):
        NavConfig(random_dynamics=True, speed_gain_range=(0.5, 1.5))
    with pytest.raises(ValueError, match="steer_offset_range"):
        NavConfig(steer_offset_range=(-0.7, 0.1))
    with pytest.raises(ValueError, match="steer_flip_prob"):
        NavConfig(steer_flip_prob=1.5)
    with pytest.raises(ValueError, match="speed_gain"):
        VehicleDynamics(speed_gain=2.0)
    with pytest.raises(ValueError, match="steer_gain"):
        VehicleDynamics(steer_gain=0.0)
    with pytest.raises(TypeError, match="dynamics"):
        carml_envs.NavTask((), (1.0, 1.0, 0.0), (8.0, 8.0, 0.0), dynamics=(0.0, 1.0, 1.0))
    assert math.isclose(VehicleDynamics(steer_gain=-1).steer_gain, -1.0)
