"""Held-out evaluation of RL² agents (sb3-contrib's ``RecurrentPPO`` on ``sb3_maml.TrialWrapper``): on each
task one trial of K episodes, the LSTM state carried across them, scored on the trial's last episode (what
the agent does once it has had K − 1 episodes to find out the task).

``python -m carml_tools.evaluate`` calls ``evaluate_trials`` for ``ppo_lstm`` zips; K is the run's own
(``env_wrapper`` in rl_zoo3's ``config.yml``) unless ``--episodes-per-trial`` says otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np

from carml_envs import ENV_ID, CarmlNavEnv
from sb3_maml.common.evaluation import Episode, classify
from sb3_maml.rl2.trial_wrapper import DEFAULT_EPISODES_PER_TRIAL, TrialWrapper


def saved_episodes_per_trial(config: dict[str, Any]) -> int:
    """K of a run from its rl_zoo3 hyperparameters (``env_wrapper`` naming ``TrialWrapper`` or
    ``vec_env_wrapper`` naming ``TrialVecEnv``, as a string or a ``{name: kwargs}`` entry, alone or in a
    list); the wrappers' default if the run names neither."""
    for key in ("env_wrapper", "vec_env_wrapper"):
        wrappers = config.get(key) or []
        for entry in wrappers if isinstance(wrappers, list) else [wrappers]:
            if isinstance(entry, dict):
                for name, kwargs in entry.items():
                    if name.endswith(("TrialWrapper", "TrialVecEnv")):
                        return int((kwargs or {}).get("episodes_per_trial", DEFAULT_EPISODES_PER_TRIAL))
    return DEFAULT_EPISODES_PER_TRIAL


def evaluate_trials(
    model: Any,
    tasks: Sequence[Any],
    env_kwargs: dict[str, Any],
    episodes_per_trial: int,
    deterministic: bool = True,
    seed: int = 0,
) -> list[Episode]:
    """One trial per task, all tasks stepped in lockstep under one batched ``predict`` (the LSTM states of
    all trials in one batch); the record of each trial's last inner episode."""
    envs = [TrialWrapper(gym.make(ENV_ID, **env_kwargs), episodes_per_trial, split="test") for _ in tasks]
    pairs = enumerate(zip(envs, tasks, strict=True))
    first = [env.reset(seed=seed + i, options={"task": task})[0] for i, (env, task) in pairs]
    obs = np.stack(first)
    n, last = len(envs), episodes_per_trial - 1
    state, starts = None, np.ones(n, dtype=bool)
    returns, lengths = np.zeros(n), np.zeros(n, dtype=int)
    xy = cast(CarmlNavEnv, envs[0].unwrapped).config.position_slice  # the robot's position in an observation
    paths: list[list[np.ndarray]] = [[o[xy].astype(np.float64)] if last == 0 else [] for o in first]
    records: dict[int, Episode] = {}
    while len(records) < n:
        actions, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
        starts = np.zeros(n, dtype=bool)
        for i, env in enumerate(envs):
            if i in records:
                continue
            next_obs, reward, terminated, _, info = env.step(actions[i])
            done_so_far, ended = info["trial_episode"], info["inner_episode_end"]
            if (done_so_far == last and not ended) or (ended and done_so_far == last + 1):
                returns[i] += reward  # a step of the trial's last inner episode: the one scored
                lengths[i] += 1
                paths[i].append(next_obs[xy].astype(np.float64))
            elif ended and done_so_far == last:  # the last inner episode starts at this observation
                paths[i] = [next_obs[xy].astype(np.float64)]
            if terminated:
                records[i] = Episode(
                    i, float(returns[i]), classify(info), int(lengths[i]), np.array(paths[i])
                )
            obs[i] = next_obs
    for env in envs:
        env.close()
    return [records[i] for i in range(n)]
