"""MetaWorldML1-v0: the benchmark's own train and test tasks behind the task API, one shared benchmark
object, success held from the first successful step, and MAML training on it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip(
    "metaworld", reason="the metaworld extra is not installed (pip install 'sb3-maml[metaworld]')"
)

import meta_rl_envs  # noqa: E402,F401  (registers the ids)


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
    assert env.ml1 is other.ml1 is env.benchmark  # built once per process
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


def _one_meta_iteration(env_id: str, **kwargs):
    """MAML on ``env_id`` for one meta-iteration of 2 tasks x 1 episode, each episode the 500-step horizon."""
    from sb3_maml import MAML

    model = MAML(
        "MlpPolicy",
        env_id,
        meta_batch_size=2,
        fast_batch_size=1,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[])),
        seed=0,
        **kwargs,
    )
    model.learn(n_meta_iterations=1)
    assert model.num_timesteps == 2 * 2 * 1 * 500
    return model


def test_maml_meta_trains_on_ml1_reach():
    _one_meta_iteration("MetaWorldML1-v0", env_kwargs=dict(task_name="reach-v3"))


@pytest.mark.slow
def test_ml10_trains_on_ten_skills_and_tests_on_five_held_out_ones():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("MetaWorldML10-v0")
    assert env.spec.max_episode_steps == 500
    ml10 = env.unwrapped
    check_env(ml10, skip_render_check=True)
    assert ml10.benchmark is gym.make("MetaWorldML10-v0").unwrapped.benchmark  # built once per process
    ml10.reset(seed=2)
    train, test = ml10.sample_tasks(200), ml10.sample_tasks(100, split="test")
    train_skills, test_skills = {t.env_name for t in train}, {t.env_name for t in test}
    assert train_skills == set(ml10.benchmark.train_classes) and len(train_skills) == 10
    assert test_skills == set(ml10.benchmark.test_classes) and len(test_skills) == 5
    assert not train_skills & test_skills
    ml10.reset(seed=2)
    assert [id(t) for t in ml10.sample_tasks(200)] == [id(t) for t in train]  # seeded

    # Setting a task switches to its skill's env; a skill's env is built once and kept.
    first, other = train[0], next(t for t in test if t.env_name != train[0].env_name)
    for task in (first, other):
        ml10.reset_task(task)
        obs, _ = ml10.reset(seed=0)
        assert (
            type(ml10.metaworld_env)
            is {**ml10.benchmark.train_classes, **ml10.benchmark.test_classes}[task.env_name]
        )
        assert ml10.observation_space.contains(obs)
    kept = ml10.metaworld_env
    ml10.reset_task(first)
    ml10.reset()
    ml10.reset_task(other)
    ml10.reset()
    assert ml10.metaworld_env is kept
    with pytest.raises(ValueError, match="not a task of ML10"):
        ml10.reset_task(ml10.benchmark)


@pytest.mark.slow
def test_maml_meta_trains_on_ml10_and_adapts_to_a_held_out_skill():
    from sb3_maml import evaluate_adaptation

    model = _one_meta_iteration("MetaWorldML10-v0")
    tasks = model.get_env().env_method("sample_tasks", 1, "test", indices=[0])[0]
    assert tasks[0].env_name in model.get_env().get_attr("benchmark", indices=[0])[0].test_classes
    result = evaluate_adaptation(model, tasks, num_steps=(0, 1))
    assert set(result) == {0, 1} and all(0 <= result[k]["success_rate"] <= 1 for k in (0, 1))
