"""CARML navigation environments: ``CarmlNav-v0``, a LIDAR car among random polygon obstacles.

Importing this package registers ``CarmlNav-v0`` (``max_episode_steps=300``) with gymnasium, and its
hidden-task families ``CarmlNavHiddenGoal-v0`` (the goal is not observed) and ``CarmlNavDynamics-v0``
(each task drives a car with hidden steering and speed parameters);
``gym.make("carml_envs:CarmlNav-v0")`` imports it on demand. The single env is `CarmlNavEnv`, the
batched SB3 vector env `CarmlNavVecEnv` (``gym.make_vec`` gives its gymnasium twin
`carml_envs.gym_vector.CarmlNavVectorEnv`), a task `NavTask`, the world constants `NavConfig`;
`record_episode` and `save_video` write episodes as GIF or MP4.
"""

from typing import Any

from gymnasium.envs.registration import register, registry

from carml_envs.config import NavConfig
from carml_envs.nav_env import CarmlNavEnv
from carml_envs.rendering import record_episode, save_video
from carml_envs.rewards import REWARDS
from carml_envs.tasks import NavTask, VehicleDynamics, check_task, make_task, sample_tasks
from carml_envs.vec_env import CarmlNavVecEnv

ENV_ID = "CarmlNav-v0"
# The hidden-task families: the same env with kwargs. The hidden goal comes without the obstacle that
# usually blocks the start-goal segment (blocking_prob 0), which would point at the goal.
FAMILIES: dict[str, dict[str, Any]] = {
    ENV_ID: {},
    "CarmlNavHiddenGoal-v0": {"hide_goal": True, "blocking_prob": 0.0},
    "CarmlNavDynamics-v0": {"random_dynamics": True},
}

for _id, _kwargs in FAMILIES.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point="carml_envs.nav_env:CarmlNavEnv",
            max_episode_steps=300,
            vector_entry_point="carml_envs.gym_vector:CarmlNavVectorEnv",
            kwargs=_kwargs,
        )

__all__ = [
    "ENV_ID",
    "FAMILIES",
    "REWARDS",
    "CarmlNavEnv",
    "CarmlNavVecEnv",
    "NavConfig",
    "NavTask",
    "check_task",
    "make_task",
    "record_episode",
    "sample_tasks",
    "save_video",
    "VehicleDynamics",
]
