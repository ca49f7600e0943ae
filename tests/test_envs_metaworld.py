"""MetaWorldML1-v0: the benchmark's own train and test tasks behind the task API, one shared benchmark
object, success held from the first successful step, and MAML training on it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip(
    "metaworld", reason="the metaworld extra is not installed (pip install 'carml[metaworld]')"
)

import sb3_maml.envs  # noqa: E402,F401  (registers the ids)


def _env() -> gym.Env:
    return gym.make("MetaWorldML1-v0", task_name="reach-v3")


def test_registered_with_gymnasiums_checks_and_metaworlds_500_step_horizon():
    from gymnasium.utils.env_checker import check_env

    env = _env()
    assert env.spec.max_episode_steps == 500
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done, steps = terminated or truncated, steps + 1
    assert truncated and steps == 500


def test_splits_are_the_benchmarks_train_and_test_tasks_from_one_shared_benchmark():
    env, other = _env().unwrapped, _env().unwrapped
    assert env.ml1 is other.ml1  # built once per process
    env.reset(seed=1)
    train, test = env.sample_tasks(30), env.sample_tasks(30, split="test")
    train_ids = {id(t) for t in env.ml1.train_tasks}
    test_ids = {id(t) for t in env.ml1.test_tasks}
    assert {id(t) for t in train} <= train_ids and {id(t) for t in test} <= test_ids
    assert not train_ids & test_ids
    env.reset(seed=1)
    assert [id(t) for t in env.sample_tasks(30)] == [id(t) for t in train]  # seeded
    env.reset_task(test[0])
    env.reset()
    assert env.get_task() is test[0]
    with pytest.raises(ValueError, match="unknown split"):
        env.sample_tasks(1, split="valid")
    with pytest.raises(ValueError, match="not a task of ML1 'reach-v3'"):
        env.reset_task({"goal": 1})
    with pytest.raises(ValueError, match="unknown ML1 task_name"):
        gym.make("MetaWorldML1-v0", task_name="reach-v9")


def test_is_success_holds_from_the_first_successful_step(monkeypatch):
    env = _env()
    env.reset(seed=0)
    inner = env.unwrapped.metaworld_env
    real_step, t = inner.step, [0]

    def step(action):  # Meta-World's step, with its success flag scripted: 1 at step 3 only
        obs, reward, terminated, truncated, info = real_step(action)
        t[0] += 1
        return obs, reward, terminated, truncated, {**info, "success": float(t[0] == 3)}

    monkeypatch.setattr(inner, "step", step)
    flags = [env.step(np.zeros(4))[4]["is_success"] for _ in range(6)]
    assert flags == [False, False, True, True, True, True]
    env.reset()
    assert env.step(np.zeros(4))[4]["is_success"] is False


def test_maml_meta_trains_on_ml1_reach():
    from sb3_maml import MAML

    model = MAML(
        "MlpPolicy",
        "MetaWorldML1-v0",
        env_kwargs=dict(task_name="reach-v3"),
        meta_batch_size=2,
        fast_batch_size=1,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[])),
        seed=0,
    )
    model.learn(n_meta_iterations=1)
    assert model.num_timesteps == 2 * 2 * 1 * 500
