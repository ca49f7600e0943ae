"""The MAML paper's locomotion families (meta_rl_envs.locomotion) against the paper's reward formulas,
with the velocity measured independently (the torso's x displacement over the frame time)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the mujoco extra is not installed (pip install 'sb3-maml[mujoco]')")

import meta_rl_envs  # noqa: E402,F401  (registers the ids)

IDS = ("HalfCheetahVel-v0", "HalfCheetahDir-v0", "AntVel-v0", "AntDir-v0")


def _torso_x(env: gym.Env) -> float:
    """The torso's x as gymnasium's v5 envs measure it: the root joint's for HalfCheetah, the torso body's
    position (from the step's forward kinematics) for the Ant."""
    data = env.unwrapped.data
    return float(data.body("torso").xpos[0] if "Ant" in env.spec.id else data.qpos[0])


def _step_measured(env: gym.Env, action: np.ndarray):
    """One step, and the torso's x velocity measured around it."""
    x_before = _torso_x(env)
    out = env.step(action)
    return out, (_torso_x(env) - x_before) / env.unwrapped.dt


@pytest.mark.parametrize("env_id", IDS)
def test_registered_with_gymnasiums_checks_and_a_200_step_horizon(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    assert env.spec.max_episode_steps == 200
    with pytest.warns(UserWarning):  # gymnasium's own note on the unbounded Box of its MuJoCo envs
        check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=0)
    env.unwrapped.reset_task(env.unwrapped.sample_tasks(1)[0])
    steps, truncated, terminated = 0, False, False
    while not (truncated or terminated):
        _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape))
        steps += 1
    assert truncated and steps == 200


@pytest.mark.parametrize(
    ("env_id", "task", "expected"),
    [
        ("HalfCheetahVel-v0", {"velocity": 1.3}, lambda v, a, c: -abs(v - 1.3) - 0.05 * a),
        ("HalfCheetahDir-v0", {"direction": -1.0}, lambda v, a, c: -v - 0.05 * a),
        ("AntVel-v0", {"velocity": 2.1}, lambda v, a, c: -abs(v - 2.1) + 1.0 - 0.005 * a - c + 0.05),
        ("AntDir-v0", {"direction": 1.0}, lambda v, a, c: v - 0.005 * a - c + 0.05),
    ],
)
def test_rewards_are_the_papers(env_id, task, expected):
    env = gym.make(env_id)
    env.reset(seed=1)
    env.unwrapped.reset_task(task)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-1, 1, env.action_space.shape)
        (_, reward, terminated, _, info), velocity = _step_measured(env, action)
        contact = 5e-4 * float(np.sum(np.square(np.clip(env.unwrapped.data.cfrc_ext, -1, 1))))
        assert reward == pytest.approx(expected(velocity, float(np.sum(action**2)), contact), abs=1e-9)
        assert info["x_velocity"] == pytest.approx(velocity)
        assert info["task"] == task
        if terminated:
            break


def test_the_ant_terminates_when_its_torso_leaves_the_healthy_height():
    env = gym.make("AntDir-v0")
    env.reset(seed=0)
    base = env.unwrapped
    qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
    qpos[2] = 1.5  # above the healthy range [0.2, 1.0]
    base.set_state(qpos, qvel)
    assert env.step(np.zeros(env.action_space.shape))[2]


@pytest.mark.parametrize("env_id", IDS)
def test_task_api_splits_and_errors(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=3)
    train = env.sample_tasks(50)
    env.reset(seed=3)
    assert env.sample_tasks(50) == train  # seeded
    test = env.sample_tasks(50, split="test")
    key = env.task_key
    values = np.array([t[key] for t in train + test])
    if key == "velocity":
        assert values.min() >= 0 and values.max() <= env.max_velocity
        assert not set(values[:50]) & set(values[50:])
    else:
        assert set(values) == {-1.0, 1.0}
    env.reset_task(train[0])
    env.reset()
    assert env.get_task() == train[0]
    with pytest.raises(ValueError, match="unknown split"):
        env.sample_tasks(2, split="valid")
    with pytest.raises(ValueError, match=f"key {key!r}"):
        env.reset_task({"goal": 1.0})


@pytest.mark.slow
def test_maml_meta_trains_on_an_id_in_subprocesses():
    """An id of an env with no batched VecEnv becomes fast_batch_size envs in the vec_env_cls asked for."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from sb3_maml import MAML

    model = MAML(
        "MlpPolicy",
        "HalfCheetahVel-v0",
        meta_batch_size=2,
        fast_batch_size=2,
        vec_env_cls=SubprocVecEnv,
        policy_kwargs=dict(net_arch=dict(pi=[16], vf=[])),
        seed=0,
    )
    assert isinstance(model.get_env(), SubprocVecEnv)
    model.learn(n_meta_iterations=1)
    assert model.num_timesteps == 2 * 2 * 2 * 200  # (inner + validation) x tasks x episodes x horizon
    model.get_env().close()
