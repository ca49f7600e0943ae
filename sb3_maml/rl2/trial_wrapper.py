"""RL² trials (Duan et al. 2016, "RL²: Fast Reinforcement Learning via Slow Reinforcement Learning") for
sb3-contrib's ``RecurrentPPO``: ``TrialWrapper`` turns any env with the task API into trials of K episodes
of one task.

A trial draws a task (``sample_tasks(1, split)``), sets it (``reset_task``) and runs K episodes of it. An
inner episode's end resets the env into the same task without ending the trial; the observation gains the
previous action, the previous reward and a flag that the previous step ended an inner episode, so that a
recurrent policy can infer the task from its experience. The trial, not the inner episode, is the episode
RecurrentPPO sees: its LSTM state is carried across the inner episodes of one task (``episode_start`` is
True only at a trial's first step) and reset between tasks. After the K-th inner episode the trial
terminates (nothing is left to earn in it). ``info["trial_episode"]`` counts the inner episodes finished
so far; at the end of each inner episode ``info["inner_episode_end"]`` is True and ``info`` is that
episode's own (``is_success`` of the last one is what SB3's Monitor reports for the trial).
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DEFAULT_EPISODES_PER_TRIAL = 5


def _task_api(env: gym.Env, name: str) -> Any:
    """``name`` from the env or one of its wrappers (gymnasium's ``get_wrapper_attr``), or a clear error."""
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        raise ValueError(
            f"TrialWrapper needs an env with the task API; {type(env.unwrapped).__name__} has no {name}"
        ) from None


def check_episodes_per_trial(episodes_per_trial: Any) -> None:
    """TypeError/ValueError unless K is an integer in [1, 20]."""
    if isinstance(episodes_per_trial, bool) or not isinstance(episodes_per_trial, int | np.integer):
        raise TypeError(f"episodes_per_trial must be an integer, got {episodes_per_trial!r}")
    if not 1 <= episodes_per_trial <= 20:
        raise ValueError(f"episodes_per_trial must be in [1, 20], got {episodes_per_trial}")


def trial_observation_space(obs_space: spaces.Box, act_space: spaces.Box) -> spaces.Box:
    """The env's observation, then the previous action, the previous reward, the inner-episode-done flag."""
    low = np.concatenate([obs_space.low.ravel(), act_space.low.ravel(), [-np.inf, 0.0]]).astype(np.float32)
    high = np.concatenate([obs_space.high.ravel(), act_space.high.ravel(), [np.inf, 1.0]]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class TrialWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """RL² trials of ``episodes_per_trial`` episodes of one task, for ``RecurrentPPO("MlpLstmPolicy", ...)``.

    :param env: an env offering ``sample_tasks(n, split)`` and ``reset_task(task)`` (on it or a wrapper),
        with a Box observation space and a Box action space
    :param episodes_per_trial: K, the inner episodes of one task per trial (1 to 20; default 5)
    :param split: which tasks the trials draw ("train"; "test" for held-out evaluation)
    """

    def __init__(
        self, env: gym.Env, episodes_per_trial: int = DEFAULT_EPISODES_PER_TRIAL, split: str = "train"
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, episodes_per_trial=episodes_per_trial, split=split)
        gym.Wrapper.__init__(self, env)
        check_episodes_per_trial(episodes_per_trial)
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, spaces.Box) or not isinstance(act_space, spaces.Box):
            raise TypeError("TrialWrapper needs Box observation and action spaces")
        self._sample_tasks = _task_api(env, "sample_tasks")
        self._reset_task = _task_api(env, "reset_task")
        self.episodes_per_trial = int(episodes_per_trial)
        self.split = split
        self._act_dim = int(np.prod(act_space.shape))
        self.observation_space = trial_observation_space(obs_space, act_space)
        self.task: Any = None
        self._episode = 0

    def _features(self, obs: np.ndarray, action: np.ndarray, reward: float, done: bool) -> np.ndarray:
        space = cast(spaces.Box, self.env.action_space)  # checked in __init__
        low, high = space.low.ravel(), space.high.ravel()
        previous = np.clip(np.asarray(action, dtype=np.float64).ravel(), low, high)
        return np.concatenate([np.asarray(obs).ravel(), previous, [reward, float(done)]]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a trial: a fresh task of ``split`` (or ``options["task"]``) and its first episode."""
        if seed is not None:  # seed the task draw too: the inner env's generator draws it
            self.env.reset(seed=seed)
        options = dict(options or {})
        task = options.pop("task", None)
        self.task = task if task is not None else self._sample_tasks(1, split=self.split)[0]
        self._reset_task(self.task)
        obs, info = self.env.reset(options=options or None)
        self._episode = 0
        info = {**info, "trial_episode": 0}
        return self._features(obs, np.zeros(self._act_dim), 0.0, False), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        if terminated or truncated:
            self._episode += 1
            info.update(inner_episode_end=True, trial_episode=self._episode)
            if self._episode >= self.episodes_per_trial:  # the trial is over: nothing left to earn in it
                return self._features(obs, action, float(reward), True), float(reward), True, False, info
            obs, _ = self.env.reset()  # the same task (reset_task holds it)
            return self._features(obs, action, float(reward), True), float(reward), False, False, info
        info.update(inner_episode_end=False, trial_episode=self._episode)
        return self._features(obs, action, float(reward), False), float(reward), False, False, info
