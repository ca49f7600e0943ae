"""RL² trials on a whole VecEnv at once: ``TrialVecEnv`` is ``TrialWrapper`` (``sb3_maml.rl2.trial_wrapper``)
as an SB3 ``VecEnvWrapper``, so that a batched env (``CarmlNavVecEnv``: hundreds of worlds in one numpy step)
keeps its speed under RL² instead of falling back to one Python env per slot.

Each slot runs trials of K inner episodes of one task, with the observation ``TrialWrapper`` gives (the
env's observation, the previous action, the previous reward, a flag that the previous step ended an inner
episode) and its episode boundaries: an inner episode's end is not a ``done`` (the slot's auto-reset starts
the next episode of the same task), the K-th is, and the next trial's first observation carries zero
features, as ``TrialWrapper.reset`` gives. It needs only the task API's promise that a task set with
``reset_task`` applies from the sub-env's next reset: when a slot starts the last episode of its trial the
next trial's task is drawn and set, so the VecEnv's own auto-reset at that episode's end starts it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_maml.common.env_util import vec_has
from sb3_maml.rl2.trial_wrapper import (
    DEFAULT_EPISODES_PER_TRIAL,
    check_episodes_per_trial,
    trial_observation_space,
)


class TrialVecEnv(VecEnvWrapper):
    """RL² trials of ``episodes_per_trial`` episodes of one task in every slot of ``venv``.

    :param venv: a VecEnv whose sub-envs offer ``sample_tasks(n, split)`` and ``reset_task(task)``, with
        Box observation and action spaces
    :param episodes_per_trial: K, the inner episodes of one task per trial (1 to 20; default 5)
    :param split: which tasks the trials draw ("train"; "test" for held-out evaluation)
    """

    def __init__(
        self, venv: VecEnv, episodes_per_trial: int = DEFAULT_EPISODES_PER_TRIAL, split: str = "train"
    ) -> None:
        check_episodes_per_trial(episodes_per_trial)
        for name in ("sample_tasks", "reset_task"):
            if not vec_has(venv, name):
                raise ValueError(f"TrialVecEnv needs a VecEnv whose sub-envs offer the task API; no {name}")
        obs_space, act_space = venv.observation_space, venv.action_space
        if not isinstance(obs_space, spaces.Box) or not isinstance(act_space, spaces.Box):
            raise TypeError("TrialVecEnv needs Box observation and action spaces")
        super().__init__(venv, observation_space=trial_observation_space(obs_space, act_space))
        self.episodes_per_trial = int(episodes_per_trial)
        self.split = split
        self._low, self._high = act_space.low.ravel(), act_space.high.ravel()
        self._act_dim = int(np.prod(act_space.shape))
        self._episode = np.zeros(self.num_envs, dtype=np.int64)  # inner episodes finished in each trial
        self.tasks: list[Any] = [None] * self.num_envs  # each slot's current trial's task
        self._next: list[Any] = [None] * self.num_envs  # the task set for the slot's next trial
        self._actions = np.zeros((self.num_envs, self._act_dim), dtype=np.float32)

    def draw_task(self, index: int) -> Any:
        """A fresh task of ``split`` for slot ``index``, drawn by its sub-env."""
        return self.venv.env_method("sample_tasks", 1, self.split, indices=[index])[0][0]

    def _set_task(self, index: int, task: Any) -> None:
        self.venv.env_method("reset_task", task, indices=[index])

    def _plan_next_trial(self, index: int) -> None:
        """Slot ``index`` starts its trial's last episode: the next trial's task applies at its end."""
        self._next[index] = self.draw_task(index)
        self._set_task(index, self._next[index])

    def _features(
        self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, ended: np.ndarray
    ) -> np.ndarray:
        previous = np.clip(np.asarray(actions, dtype=np.float64).reshape(len(obs), -1), self._low, self._high)
        flat = np.asarray(obs).reshape(len(obs), -1)
        return np.concatenate(
            [
                flat,
                previous,
                np.asarray(rewards, np.float64)[:, None],
                np.asarray(ended, np.float64)[:, None],
            ],
            1,
        ).astype(np.float32)

    def reset(self) -> VecEnvObs:
        """Start a trial in every slot: a fresh task of ``split`` and its first episode."""
        for i in range(self.num_envs):
            self.tasks[i] = self.draw_task(i)
            self._set_task(i, self.tasks[i])
        obs = self.venv.reset()
        self._episode[:] = 0
        if self.episodes_per_trial == 1:
            for i in range(self.num_envs):
                self._plan_next_trial(i)
        zeros = np.zeros(self.num_envs)
        return self._features(np.asarray(obs), np.zeros((self.num_envs, self._act_dim)), zeros, zeros)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, inner_dones, infos = self.venv.step_wait()
        obs = np.asarray(obs)
        features = self._features(obs, self._actions, rewards, inner_dones)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos = list(infos)  # the VecEnv's own per-step dicts, annotated in place (SB3's wrappers do so)
        for i in np.flatnonzero(inner_dones).tolist():
            self._episode[i] += 1
            infos[i].update(inner_episode_end=True, trial_episode=int(self._episode[i]))
            if self._episode[i] >= self.episodes_per_trial:  # the trial is over: the next one has begun
                dones[i] = True
                terminal = infos[i].get("terminal_observation", obs[i])
                infos[i]["terminal_observation"] = self._features(
                    np.asarray(terminal)[None], self._actions[i : i + 1], rewards[i : i + 1], np.ones(1)
                )[0]
                infos[i]["TimeLimit.truncated"] = False  # the trial ends by design: nothing to bootstrap
                self.tasks[i], self._next[i] = self._next[i], None
                self._episode[i] = 0
                features[i] = self._features(
                    obs[i : i + 1], np.zeros((1, self._act_dim)), np.zeros(1), np.zeros(1)
                )[0]
                if self.episodes_per_trial == 1:
                    self._plan_next_trial(i)
            else:
                infos[i].pop("terminal_observation", None)  # not an episode end for the learner
                infos[i].pop("TimeLimit.truncated", None)
                if self._episode[i] == self.episodes_per_trial - 1:
                    self._plan_next_trial(i)
        for i in np.flatnonzero(~inner_dones).tolist():
            infos[i].update(inner_episode_end=False, trial_episode=int(self._episode[i]))
        return features, rewards, dones, infos
