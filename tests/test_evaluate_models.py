"""``carml_tools.evaluate`` on real models: batched rollouts against single-env episodes, MAML rows against
``evaluate_adaptation``, algorithm detection and rl_zoo3's saved settings."""

from __future__ import annotations

import subprocess
import sys
from collections import OrderedDict
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3 import PPO, SAC, TD3

import carml_envs
from carml_tools.evaluate import (
    detect_algo,
    evaluate_maml,
    evaluate_policy_on_tasks,
    held_out_tasks,
    main,
    make_eval_env,
    saved_env_kwargs,
)
from sb3_maml import MAML, AdaptedPolicy, evaluate_adaptation
from sb3_maml.common.adaptation import adaptation_path

ENV_KWARGS = {"reward": "r1", "goal_bonus": 0.0, "horizon": 40}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    td3 = TD3("MlpPolicy", gym.make("CarmlNav-v0", **ENV_KWARGS), learning_starts=50, batch_size=16, seed=0)
    td3.learn(120)
    td3.save(root / "td3.zip")
    maml = MAML(
        "MlpPolicy", carml_envs.CarmlNavVecEnv(4, **ENV_KWARGS), meta_batch_size=2, fast_batch_size=2, seed=0
    )
    maml.learn(1)
    maml.save(root / "maml.zip")
    return root, td3, maml


def single_env_episode(model, task) -> tuple[float, str, int]:
    """Reference: the task in a plain gym.make env, one deterministic episode, step by step."""
    env = gym.make("CarmlNav-v0", **ENV_KWARGS)
    obs, _ = env.reset(seed=0, options={"task": task})
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            outcome = "collision" if info["collision"] else "success" if info["is_success"] else "timeout"
            return total, outcome, steps


def test_batched_rollout_equals_single_env_episodes(models):
    _, td3, _ = models
    tasks = held_out_tasks(6, ENV_KWARGS, seed=3)
    episodes = evaluate_policy_on_tasks(td3, tasks, ENV_KWARGS, seed=3)
    assert [e.task for e in episodes] == list(range(6))
    for task, episode in zip(tasks, episodes, strict=True):
        ret, outcome, length = single_env_episode(td3, task)
        assert episode.ret == pytest.approx(ret, rel=1e-5, abs=1e-4)
        assert (episode.outcome, episode.length) == (outcome, length)


def test_held_out_tasks_are_the_test_split_and_reproducible():
    a, b = held_out_tasks(4, ENV_KWARGS, seed=5), held_out_tasks(4, ENV_KWARGS, seed=5)
    assert [t.goal for t in a] == [t.goal for t in b]
    env = gym.make("CarmlNav-v0", **ENV_KWARGS)
    env.reset(seed=5)
    train = env.unwrapped.sample_tasks(4, split="train")
    assert [t.goal for t in a] != [t.goal for t in train]
    assert [t.goal for t in held_out_tasks(4, ENV_KWARGS, seed=5, split="train")] == [t.goal for t in train]
    with pytest.raises(ValueError, match="n_tasks"):
        held_out_tasks(0, ENV_KWARGS, seed=0)


def test_stochastic_maml_rows_match_evaluate_adaptation(models):
    _, _, maml = models
    tasks = held_out_tasks(3, ENV_KWARGS, seed=1)
    args = SimpleNamespace(adaptation_episodes=2, num_steps=[0, 1], seed=1, stochastic=True, fast_lr=None)
    rows = evaluate_maml(maml, "m", tasks, ENV_KWARGS, args)
    th.manual_seed(1)
    reference = evaluate_adaptation(
        maml, tasks, (0, 1), n_episodes=2, env=make_eval_env(6, ENV_KWARGS, seed=1)
    )
    assert [r.adaptation_steps for r in rows] == ["0", "1"]
    for row, k in zip(rows, (0, 1), strict=True):
        ref = reference[k]
        assert row.n_episodes == ref["n_episodes"] == 6
        assert row.mean_return[0] == pytest.approx(ref["mean_return"], rel=1e-6)
        assert row.rates["success"][0] == pytest.approx(ref["success_rate"])
        assert row.rates["collision"][0] == pytest.approx(ref["collision_rate"])
        assert row.rates["timeout"][0] == pytest.approx(1 - ref["success_rate"] - ref["collision_rate"])


def test_deterministic_maml_rows_score_the_adapted_policies_one_episode_per_task(models):
    _, _, maml = models
    tasks = held_out_tasks(3, ENV_KWARGS, seed=2)
    args = SimpleNamespace(adaptation_episodes=2, num_steps=[0, 1], seed=2, stochastic=False, fast_lr=None)
    rows = evaluate_maml(maml, "m", tasks, ENV_KWARGS, args)
    assert [(r.adaptation_steps, r.n_episodes) for r in rows] == [("0", 3), ("1", 3)]
    # Reference: the same seeded adaptation through MAML.adapt's parameters, each task in a plain env.
    th.manual_seed(2)
    venv = make_eval_env(6, ENV_KWARGS, seed=2)
    path = list(adaptation_path(maml, venv, tasks, 1, 2, sample_last=False))
    for row, (_, params, _) in zip(rows, path, strict=True):
        outcomes = [single_env_episode(AdaptedPolicy(maml.policy, params[m]), t) for m, t in enumerate(tasks)]
        assert row.mean_return[0] == pytest.approx(np.mean([o[0] for o in outcomes]), rel=1e-5, abs=1e-4)
        assert row.rates["success"][0] == np.mean([o[1] == "success" for o in outcomes])
        assert row.rates["collision"][0] == np.mean([o[1] == "collision" for o in outcomes])
    assert not th.equal(path[0][1][0], path[1][1][0])  # the inner step moved the parameters


def test_detect_algo(models, tmp_path):
    root = models[0]
    assert detect_algo(root / "td3.zip") == "td3"
    assert detect_algo(root / "maml.zip") == "maml"
    PPO("MlpPolicy", "Pendulum-v1", n_steps=8, batch_size=8).save(tmp_path / "ppo.zip")
    assert detect_algo(tmp_path / "ppo.zip") == "ppo"
    SAC("MlpPolicy", "Pendulum-v1", buffer_size=10).save(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match="pass --algo"):
        detect_algo(tmp_path / "sac.zip")


def test_saved_env_kwargs_reads_rl_zoo3_files(tmp_path):
    run = tmp_path / "CarmlNav-v0"
    run.mkdir()
    config = OrderedDict([("env_kwargs", {"reward": "r1", "goal_bonus": 0.0}), ("policy", "MlpPolicy")])
    (run / "config.yml").write_text(yaml.dump(config))  # how rl_zoo3 writes it (an OrderedDict tag)
    (run / "args.yml").write_text(yaml.dump(OrderedDict([("env_kwargs", {"goal_bonus": 5.0, "horizon": 9})])))
    assert saved_env_kwargs(tmp_path / "CarmlNav-v0.zip") == {"reward": "r1", "goal_bonus": 5.0, "horizon": 9}
    assert saved_env_kwargs(tmp_path / "elsewhere" / "model.zip") == {}
    # A hidden-task family's run: its registered kwargs first, the run's own on top (the oracle's).
    family = tmp_path / "CarmlNavHiddenGoal-v0"
    family.mkdir()
    (family / "config.yml").write_text(yaml.dump(OrderedDict([("env_kwargs", {"observe_task": True})])))
    assert saved_env_kwargs(tmp_path / "CarmlNavHiddenGoal-v0.zip") == {
        "hide_goal": True,
        "blocking_prob": 0.0,
        "observe_task": True,
    }
    tasks = held_out_tasks(2, saved_env_kwargs(tmp_path / "CarmlNavHiddenGoal-v0.zip"), seed=0)
    env = gym.make("CarmlNavHiddenGoal-v0", observe_task=True)
    env.reset(seed=0)
    assert tasks == env.unwrapped.sample_tasks(2, split="test")


def test_cli_rejects_missing_model_before_evaluating_any(models, tmp_path):
    good = str(models[0] / "td3.zip")
    with pytest.raises(ValueError, match="not found: .*nope.zip"):
        main([good, str(tmp_path / "nope.zip"), "--out", str(tmp_path / "t")])
    assert not (tmp_path / "t.md").exists()
    for flag in ("--adaptation-episodes", "--episodes-per-task", "--n-tasks"):
        with pytest.raises(ValueError, match=flag):
            main([good, flag, "0", "--out", str(tmp_path / "t")])


@pytest.mark.slow
def test_cli_exits_2_with_one_line_for_missing_or_corrupt_zips(models, tmp_path):
    good = models[0] / "td3.zip"
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(good.read_bytes()[:2000])
    out = subprocess.run(
        [sys.executable, "-m", "carml_tools.evaluate", str(good), str(corrupt), str(tmp_path / "nope.zip")],
        capture_output=True, text=True, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2 and out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert "corrupt.zip is corrupt or truncated" in line and "not found" in line and "nope.zip" in line


def test_cli_td3_table_is_reproducible(models, tmp_path):
    root = models[0]
    argv = [
        str(root / "td3.zip"),
        "--n-tasks",
        "5",
        "--env-kwargs",
        "horizon:40",
        "reward:'r1'",
        "goal_bonus:0.0",
    ]
    first = main([*argv, "--out", str(tmp_path / "a")])
    second = main([*argv, "--out", str(tmp_path / "b.05")])  # a dotted name keeps its dot
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.05.csv").read_text()
    assert (tmp_path / "a.md").read_text() == (tmp_path / "b.05.md").read_text()
    assert first[0].n_tasks == 5 and np.isfinite(second[0].mean_return).all()
