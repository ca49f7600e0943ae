"""CARML navigation environments: ``CarmlNav-v0``, a LIDAR car among random polygon obstacles.

Importing this package registers ``CarmlNav-v0`` (``max_episode_steps=300``) with gymnasium;
``gym.make("carml_envs:CarmlNav-v0")`` imports it on demand. The single env is `CarmlNavEnv`, the
batched SB3 vector env `CarmlNavVecEnv` (``gym.make_vec`` gives its gymnasium twin
`carml_envs.gym_vector.CarmlNavVectorEnv`), a task `NavTask`, the world constants `NavConfig`;
`record_episode` and `save_video` write episodes as GIF or MP4.
"""

from gymnasium.envs.registration import register, registry

from carml_envs.config import NavConfig
from carml_envs.nav_env import CarmlNavEnv
from carml_envs.rendering import record_episode, save_video
from carml_envs.rewards import REWARDS
from carml_envs.tasks import NavTask, check_task, make_task, sample_tasks
from carml_envs.vec_env import CarmlNavVecEnv

ENV_ID = "CarmlNav-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="carml_envs.nav_env:CarmlNavEnv",
        max_episode_steps=300,
        vector_entry_point="carml_envs.gym_vector:CarmlNavVectorEnv",
    )

__all__ = [
    "ENV_ID",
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
]
