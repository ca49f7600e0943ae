"""`CarmlNavVecEnv` and the gymnasium vector entry point against independent single envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor
from vec_equality import seeded_alike

from carml_envs import CarmlNavEnv, CarmlNavVecEnv


def test_vec_env_equals_single_envs_with_auto_reset():
    """Same seeds and tasks, same actions: identical obs, rewards, dones, infos, terminal obs."""
    n, seed, kwargs = 6, 11, {"horizon": 40}
    vec, singles = seeded_alike(n, seed, **kwargs)
    tasks = vec.sample_tasks(2)
    for i in (0, 3):  # fixed tasks for some sub-envs, fresh tasks per episode for the others
        vec.env_method("reset_task", tasks[i // 3], indices=[i])
        singles[i].reset_task(tasks[i // 3])
    obs = vec.reset()
    np.testing.assert_array_equal(obs, np.stack([env.reset()[0] for env in singles]))
    rng = np.random.default_rng(0)
    kinds = {"collision": 0, "truncated": 0, "success": 0}
    for _ in range(150):
        actions = rng.uniform(-1.2, 1.2, (n, 2)).astype(np.float32)
        actions[:, 0] = np.abs(actions[:, 0]) * (rng.random(n) < 0.5)  # slow enough to reach the horizon
        obs, rewards, dones, infos = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, terminated, truncated, info = env.step(actions[i])
            assert rewards[i] == np.float32(r) and dones[i] == (terminated or truncated)
            assert infos[i]["TimeLimit.truncated"] == (truncated and not terminated)
            for key in ("is_success", "collision", "dist_to_goal", "clearance"):
                assert infos[i][key] == info[key]
            if terminated or truncated:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                kinds["collision"] += info["collision"]
                kinds["success"] += info["is_success"]
                kinds["truncated"] += truncated
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[i], o)
    assert kinds["collision"] > 0 and kinds["truncated"] > 0
    assert vec.env_method("get_task", indices=[3]) == [tasks[1]]


def test_env_method_and_attrs():
    vec = CarmlNavVecEnv(3)
    vec.seed(5)
    vec.reset()
    single = CarmlNavEnv()
    single.reset(seed=7)
    assert vec.env_method("sample_tasks", 2, indices=[2])[0] == single.sample_tasks(2)
    assert vec.get_attr("config", indices=[0])[0] is vec.config
    assert vec.env_is_wrapped(gym.Wrapper) == [False] * 3
    task = vec.sample_tasks(1, split="test")[0]
    vec.set_tasks([task, None, task])
    vec.reset()
    assert [t == task for t in vec.env_method("get_task")] == [True, False, True]
    with pytest.raises(ValueError, match="outside the arena"):
        bad = type(task)((), (5.0, 5.0, 0.0), (20.0, 5.0, 0.0))
        vec.env_method("reset_task", bad, indices=[1])
    with pytest.raises(ValueError, match="finite"):
        vec.step(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="number of envs"):
        CarmlNavVecEnv(0)


def test_sb3_ppo_runs_on_vec_env():
    vec = VecMonitor(CarmlNavVecEnv(4, reward="r2"))
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps == 256


@pytest.mark.parametrize(
    "kwargs", [{}, {"relative_goal": True}, {"relative_goal": True, "normalize_obs": True}], ids=str
)
def test_gymnasium_vector_entry_point_equals_single_envs(kwargs):
    n = 4
    vec = gym.make_vec(
        "CarmlNav-v0", num_envs=n, vectorization_mode="vector_entry_point", horizon=30, **kwargs
    )
    singles = [CarmlNavEnv(horizon=30, **kwargs) for _ in range(n)]
    obs, _ = vec.reset(seed=2)
    np.testing.assert_array_equal(obs, np.stack([e.reset(seed=2 + i)[0] for i, e in enumerate(singles)]))
    pending = [False] * n
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(80):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:  # next-step autoreset: this step only resets sub-env i
                o, _ = env.reset()
                r, done = 0.0, False
                pending[i] = False
            else:
                o, r, te, tr, _ = env.step(actions[i])
                done = te or tr
                pending[i] = done
                ended += done
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r and (terminated[i] or truncated[i]) == done
    assert ended > 0 and vec.unwrapped.config.horizon == 30


def test_step_subset_steps_those_sub_envs_as_a_full_step_would_and_leaves_the_others():
    full, part = CarmlNavVecEnv(4, horizon=5), CarmlNavVecEnv(4, horizon=5)
    full.seed(3)
    part.seed(3)
    np.testing.assert_array_equal(full.reset(), part.reset())
    rng = np.random.default_rng(0)
    for _ in range(7):  # past the horizon: auto-resets on both sides
        actions = rng.uniform(-1, 1, size=(4, 2)).astype(np.float32)
        obs, rewards, dones, infos = full.step(actions)
        first = part.step_subset([2, 0], actions[[2, 0]])
        second = part.step_subset([1, 3], actions[[1, 3]])
        for (sub_obs, sub_rew, sub_done, sub_infos), rows in ((first, [2, 0]), (second, [1, 3])):
            np.testing.assert_array_equal(sub_obs, obs[rows])
            np.testing.assert_array_equal(sub_rew, rewards[rows])
            np.testing.assert_array_equal(sub_done, dones[rows])
            assert [i["TimeLimit.truncated"] for i in sub_infos] == [
                infos[r]["TimeLimit.truncated"] for r in rows
            ]
    with pytest.raises(ValueError, match="sub-env indices"):
        part.step_subset([4], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="repeat"):
        part.step_subset([1, 1], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="actions must have shape"):
        part.step_subset([1], np.zeros((2, 2)))
