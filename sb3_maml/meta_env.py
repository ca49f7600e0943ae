"""What a meta-RL env must offer: Box spaces and the task API (``sample_tasks(n)``, ``reset_task(task)`` or
``set_task(task)``) on the env or one of its wrappers, or on a VecEnv's sub-envs. Checked when a model is
built or given an env, so a missing method is named at once rather than deep inside a meta-iteration."""

from __future__ import annotations

import gymnasium as gym
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

_SET_TASK_NAMES = ("reset_task", "set_task")


def vec_has(env: VecEnv, name: str) -> bool:
    """Whether a VecEnv's sub-envs (or the VecEnv itself, for batched envs) offer ``name``."""
    try:
        if env.has_attr(name):
            return True
    except Exception:  # some VecEnvs cannot look attributes up; fall back to the object itself
        pass
    return hasattr(env.unwrapped, name)


def wrapped_has(env: gym.Env, name: str) -> bool:
    """Whether ``env`` or any wrapper down to the unwrapped env offers ``name`` (gymnasium's
    ``get_wrapper_attr`` lookup, which is also how a ``DummyVecEnv`` finds it)."""
    while True:
        if hasattr(env, name):  # a gymnasium Wrapper forwards no attributes: each level is asked
            return True
        if not isinstance(env, gym.Wrapper):
            return False
        env = env.env


def check_meta_env(env: gym.Env | VecEnv) -> None:
    """Raise TypeError/ValueError unless ``env`` has Box observation and action spaces and the task API."""
    if not isinstance(env, (gym.Env, VecEnv)):
        raise TypeError(f"env must be an env id, a gymnasium Env or an SB3 VecEnv, got {type(env).__name__}")
    if not isinstance(env.observation_space, spaces.Box):
        raise TypeError(f"MAML needs a Box observation space, got {env.observation_space}")
    if not isinstance(env.action_space, spaces.Box):
        raise TypeError(f"MAML needs a continuous (Box) action space, got {env.action_space}")
    if isinstance(env, VecEnv):
        has = lambda name: vec_has(env, name)  # noqa: E731
    else:
        has = lambda name: wrapped_has(env, name)  # noqa: E731
    missing = [] if has("sample_tasks") else ["sample_tasks(n)"]
    if not any(has(name) for name in _SET_TASK_NAMES):
        missing.append("reset_task(task) (or set_task(task))")
    if missing:
        raise ValueError(
            f"MAML needs an env whose unwrapped env offers the task API; missing: {', '.join(missing)}"
        )
