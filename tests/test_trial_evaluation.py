"""The RL² rows of ``carml_tools.evaluate``: a ``RecurrentPPO`` zip on ``TrialWrapper`` trials is detected,
its K is read from the run's config, and each held-out task's row is the last episode of one trial, as a
plain step-by-step loop over one env finds it."""

from __future__ import annotations

from collections import OrderedDict

import gymnasium as gym
import numpy as np
import pytest
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.vec_env import DummyVecEnv

from carml_tools.evaluate import detect_algo, held_out_tasks, main
from carml_tools.trial_evaluation import evaluate_trials, saved_episodes_per_trial
from sb3_maml import TrialWrapper

ENV_ID, K = "CarmlNavHiddenGoal-v0", 2
KWARGS = {"hide_goal": True, "blocking_prob": 0.0, "horizon": 8}


@pytest.fixture(scope="module")
def rl2_zip(tmp_path_factory):
    """A tiny RL² run in rl_zoo3's layout: <run>/<env>.zip and <run>/<env>/config.yml with its wrapper."""
    run = tmp_path_factory.mktemp("ppo_lstm") / f"{ENV_ID}_1"
    (run / ENV_ID).mkdir(parents=True)

    def make():
        return TrialWrapper(gym.make(ENV_ID, horizon=8, max_episode_steps=8), episodes_per_trial=K)

    model = RecurrentPPO("MlpLstmPolicy", DummyVecEnv([make]), n_steps=32, batch_size=16, n_epochs=1, seed=0)
    model.learn(64)
    model.save(run / f"{ENV_ID}.zip")
    config = OrderedDict(
        [
            ("env_wrapper", [{"sb3_maml.TrialWrapper": {"episodes_per_trial": K}}]),
            ("env_kwargs", {"horizon": 8}),
        ]
    )
    (run / ENV_ID / "config.yml").write_text(yaml.dump(config))
    return run / f"{ENV_ID}.zip", model


def _last_episode_one_task(model, task) -> tuple[float, int]:
    """Reference: one trial in one env, step by step; the last inner episode's return and length."""
    env = TrialWrapper(gym.make("CarmlNav-v0", **KWARGS), episodes_per_trial=K)
    obs, _ = env.reset(options={"task": task})
    state, start, ret, length = None, np.ones(1, dtype=bool), 0.0, 0
    while True:
        action, state = model.predict(obs[None], state=state, episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        obs, reward, terminated, _, info = env.step(action[0])
        if info["trial_episode"] == K - 1 and not info["inner_episode_end"] or terminated:
            ret, length = ret + reward, length + 1
        if terminated:
            return ret, length


def test_rl2_rows_score_the_last_episode_of_one_trial_per_task(rl2_zip, tmp_path):
    path, model = rl2_zip
    assert detect_algo(path) == "ppo_lstm"
    assert (
        saved_episodes_per_trial({"env_wrapper": [{"sb3_maml.TrialWrapper": {"episodes_per_trial": 7}}]}) == 7
    )
    batched = {"vec_env_wrapper": [{"sb3_maml.TrialVecEnv": {"episodes_per_trial": 4}}]}
    assert saved_episodes_per_trial(batched) == 4
    assert saved_episodes_per_trial({}) == 5
    tasks = held_out_tasks(3, KWARGS, seed=0)
    episodes = evaluate_trials(model, tasks, KWARGS, K)
    for task, episode in zip(tasks, episodes, strict=True):
        ret, length = _last_episode_one_task(model, task)
        assert episode.length == length == len(episode.path) - 1
        assert episode.ret == pytest.approx(ret, rel=1e-4, abs=1e-4)
    (row,) = main([str(path), "--n-tasks", "3", "--out", str(tmp_path / "e")])
    assert (row.algo, row.adaptation_steps, row.n_tasks, row.n_episodes) == (
        "ppo_lstm",
        f"trial of {K}",
        3,
        3,
    )
