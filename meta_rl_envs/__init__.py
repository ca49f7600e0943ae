"""Standard meta-RL benchmark envs for ``sb3_maml``, with the task API (``sample_tasks(n, split=...)``,
``reset_task``, ``get_task``). Importing this package registers them with gymnasium; the algorithm core
never imports it (an unregistered id finds it through the ``gymnasium.envs`` entry point).

- ``Navigation2D-v0``: the MAML paper's 2-D point navigation, horizon 100 (``navigation.py``).
- ``HalfCheetahVel-v0``, ``HalfCheetahDir-v0``, ``AntVel-v0``, ``AntDir-v0``: the MAML paper's locomotion
  families on gymnasium's MuJoCo v5 envs, horizon 200 (``locomotion.py``; the ``mujoco`` extra). Their
  module is imported by ``gym.make`` only, so registering them needs no MuJoCo.
- ``MetaWorldML1-v0`` (``task_name=``, e.g. ``"reach-v3"``) and ``MetaWorldML10-v0``: Meta-World's ML1 and
  ML10 benchmarks with their own train and test tasks, horizon 500 (``metaworld_benchmarks.py``; the
  ``metaworld`` extra).
"""

from gymnasium.envs.registration import register, registry

from meta_rl_envs.navigation import Navigation2DEnv, Navigation2DVecEnv

if "Navigation2D-v0" not in registry:
    register(
        id="Navigation2D-v0", entry_point="meta_rl_envs.navigation:Navigation2DEnv", max_episode_steps=100
    )

for _name in ("HalfCheetahVel", "HalfCheetahDir", "AntVel", "AntDir"):
    if f"{_name}-v0" not in registry:
        register(id=f"{_name}-v0", entry_point=f"meta_rl_envs.locomotion:{_name}Env", max_episode_steps=200)

for _name in ("ML1", "ML10"):
    if f"MetaWorld{_name}-v0" not in registry:
        register(
            id=f"MetaWorld{_name}-v0",
            entry_point=f"meta_rl_envs.metaworld_benchmarks:MetaWorld{_name}Env",
            max_episode_steps=500,
        )

__all__ = ["Navigation2DEnv", "Navigation2DVecEnv"]
