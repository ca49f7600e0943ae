"""The env a meta-algorithm gets: what it must offer, and which VecEnv an env id becomes.

What it must offer: Box spaces and the task API (``sample_tasks(n)``, ``reset_task(task)`` or
``set_task(task)``) on the env or one of its wrappers, or on a VecEnv's sub-envs. Checked when a model is
built or given an env, so a missing method is named at once rather than deep inside a meta-iteration.

Which VecEnv: the env's own batched VecEnv if its class declares one, else SB3's. An env class may name a
batched SB3 VecEnv for itself as the class attribute ``sb3_vec_env_cls``, a callable with SB3's
``vec_env_cls`` signature (env factories, ``**vec_env_kwargs``) -> VecEnv that steps all the envs in one
call (``carml_envs.CarmlNavEnv`` does). A meta-algorithm then gives an id one slot per (task, episode) of a
meta-batch, so a whole meta-batch is sampled in one round; other ids get ``fast_batch_size`` copies in
SB3's ``DummyVecEnv`` (or the ``vec_env_cls`` asked for). Nothing here knows a particular env.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import warnings
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec, load_env_creator
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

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
        raise TypeError(f"a meta-algorithm needs a Box observation space, got {env.observation_space}")
    if not isinstance(env.action_space, spaces.Box):
        raise TypeError(f"a meta-algorithm needs a continuous (Box) action space, got {env.action_space}")
    if isinstance(env, VecEnv):
        has = lambda name: vec_has(env, name)  # noqa: E731
    else:
        has = lambda name: wrapped_has(env, name)  # noqa: E731
    missing = [] if has("sample_tasks") else ["sample_tasks(n)"]
    if not any(has(name) for name in _SET_TASK_NAMES):
        missing.append("reset_task(task) (or set_task(task))")
    if missing:
        raise ValueError(
            "a meta-algorithm needs an env whose unwrapped env offers the task API; missing: "
            + ", ".join(missing)
        )


VecEnvClass = Callable[..., VecEnv]


ENV_PLUGIN_GROUP = "gymnasium.envs"


def find_spec(env_id: str) -> EnvSpec:
    """gymnasium's spec of ``env_id``. A ``module:``-qualified id imports its module first; an id not
    registered yet imports the packages that declare envs under the ``gymnasium.envs`` entry-point group
    (as ``carml_envs`` does in its ``pyproject.toml``), then is looked up again."""
    module, _, name = env_id.rpartition(":")
    if module:
        importlib.import_module(module)
        return gym.spec(name)
    try:
        return gym.spec(env_id)
    except gym.error.Error:
        for entry_point in importlib.metadata.entry_points(group=ENV_PLUGIN_GROUP):
            try:  # a module registers its ids on import, a function when called
                loaded = entry_point.load()
                if inspect.isfunction(loaded):
                    loaded()
            except Exception as error:  # one broken plugin must not hide the others (gymnasium's rule)
                warnings.warn(f"env plugin {entry_point.name!r} failed to load: {error}", stacklevel=2)
        return gym.spec(env_id)


def declared_vec_env_cls(env_id: str) -> VecEnvClass | None:
    """The ``sb3_vec_env_cls`` of the class registered for ``env_id`` (see ``find_spec``), or None."""
    entry_point = find_spec(env_id).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    return getattr(creator, "sb3_vec_env_cls", None)


def auto_vec_env(env_fns: Sequence[Callable[[], gym.Env]], **vec_env_kwargs: Any) -> VecEnv:
    """A ``vec_env_cls``: the envs' declared batched VecEnv, else ``DummyVecEnv``. One factory is called
    to find the env's class; that env is handed on, not thrown away."""
    if not env_fns:
        raise ValueError("auto_vec_env needs at least one env factory")
    probe = env_fns[0]()
    env_fns = [lambda: probe, *env_fns[1:]]
    batched = getattr(type(probe.unwrapped), "sb3_vec_env_cls", None)
    return (batched or DummyVecEnv)(env_fns, **vec_env_kwargs)


def make_meta_vec_env(
    env_id: str,
    meta_batch_size: int,
    fast_batch_size: int,
    env_kwargs: dict[str, Any] | None = None,
    vec_env_cls: VecEnvClass | None = None,
) -> VecEnv:
    """The VecEnv MAML builds for an id: ``meta_batch_size * fast_batch_size`` slots of the env's batched
    VecEnv when it declares one and ``vec_env_cls`` is None, else ``fast_batch_size`` envs in
    ``vec_env_cls`` (default ``DummyVecEnv``); each made by ``gym.make(env_id, **env_kwargs)``."""
    batched = declared_vec_env_cls(env_id) if vec_env_cls is None else None
    n_envs = meta_batch_size * fast_batch_size if batched is not None else fast_batch_size
    # The spec, not the id: a subprocess (SubprocVecEnv) imports its entry point without the plugins.
    env_fns: list[Callable[[], gym.Env]] = [
        partial(gym.make, find_spec(env_id), **(env_kwargs or {}))
    ] * n_envs
    return (batched or vec_env_cls or DummyVecEnv)(env_fns)
