"""Gymnasium / SB3 API conformance, registration, task API, determinism and input validation."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import shapely
from gymnasium.utils.env_checker import check_env as gym_check_env
from shapely.geometry import LineString, Point, Polygon, box
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import carml_envs
from carml_envs import CarmlNavEnv, NavTask, make_task
from carml_envs.tasks import SPLITS, split_of


def test_gymnasium_and_sb3_check_env():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        gym_check_env(gym.make("CarmlNav-v0").unwrapped)
        sb3_check_env(CarmlNavEnv(), warn=True)
        sb3_check_env(CarmlNavEnv(normalize_obs=True), warn=True)


@pytest.mark.slow
def test_registration_without_prior_import():
    code = "import gymnasium as gym; e = gym.make('carml_envs:CarmlNav-v0'); print(e.spec.max_episode_steps)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "300"


def test_import_twice_is_harmless():
    import importlib

    importlib.reload(carml_envs)
    env = gym.make("CarmlNav-v0", reward="r1", goal_bonus=0)
    assert env.unwrapped.config.goal_bonus == 0.0 and env.spec.max_episode_steps == 300


def test_config_has_contract_fields():
    cfg = gym.make("CarmlNav-v0").unwrapped.config
    for name in (
        "arena_size",
        "lidar_beams",
        "lidar_fov",
        "lidar_range",
        "robot_radius",
        "goal_radius",
        "dt",
    ):
        assert hasattr(cfg, name)
    for name in ("horizon", "max_speed", "max_steer", "wheelbase"):
        assert hasattr(cfg, name)
    assert cfg.lidar_beams == 129 and cfg.lidar_fov == pytest.approx(math.pi) and cfg.horizon == 300
    with pytest.raises(AttributeError):
        cfg.arena_size = 3.0  # frozen


def test_observation_layout(nav_config):
    env = CarmlNavEnv()
    obs, _ = env.reset(seed=4)
    task = env.get_task()
    assert obs.shape == (135,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[129:132], task.start, atol=1e-6)
    np.testing.assert_allclose(obs[132:135], task.goal, atol=1e-6)
    assert obs[:129].min() > 0 and obs[:129].max() <= nav_config.lidar_range
    norm = CarmlNavEnv(normalize_obs=True)
    nobs, _ = norm.reset(seed=4)
    np.testing.assert_allclose(nobs[:129], obs[:129] / nav_config.lidar_range, atol=1e-6)
    np.testing.assert_allclose(nobs[129:131], obs[129:131] / 5.0 - 1.0, atol=1e-6)
    np.testing.assert_allclose(nobs[131], obs[131] / np.pi, atol=1e-6)
    assert norm.observation_space.contains(nobs)


def test_tasks_are_seeded_and_splits_disjoint(nav_config):
    assert make_task(123, nav_config) == make_task(123, nav_config)
    assert make_task(123, nav_config) != make_task(124, nav_config)
    env = CarmlNavEnv()
    env.reset(seed=7)
    train, test = env.sample_tasks(30), env.sample_tasks(30, split="test")
    env.reset(seed=7)
    assert env.sample_tasks(30) == train  # reproducible from reset(seed)
    assert all(split_of(t.seed) == "train" for t in train) and all(split_of(t.seed) == "test" for t in test)
    assert not set(train) & set(test)
    (lo_train, hi_train), (lo_test, hi_test) = SPLITS["train"], SPLITS["test"]
    assert hi_train <= lo_test or hi_test <= lo_train
    assert all(make_task(t.seed, nav_config) == t for t in test)


def test_generated_tasks_respect_layout_rules(nav_config):
    r, gap = nav_config.robot_radius, nav_config.obstacle_gap
    blocked = 0
    for seed in range(60):
        task = make_task(seed, nav_config)
        start, goal = Point(task.start[:2]), Point(task.goal[:2])
        assert start.distance(goal) >= nav_config.min_start_goal_dist
        assert len(task.obstacles) <= nav_config.n_obstacles[1]
        inner = box(gap, gap, nav_config.arena_size - gap, nav_config.arena_size - gap)
        for i, poly in enumerate(task.obstacles):
            assert inner.contains(poly) and poly.distance(start) > r + gap and poly.distance(goal) > r + gap
            assert all(poly.distance(other) >= gap for other in task.obstacles[i + 1 :])
        free = box(r, r, nav_config.arena_size - r, nav_config.arena_size - r).difference(
            shapely.union_all([p.buffer(r) for p in task.obstacles])
        )
        assert free.geom_type == "Polygon" and free.contains(start) and free.contains(goal)  # reachable
        blocked += any(p.intersects(LineString([task.start[:2], task.goal[:2]])) for p in task.obstacles)
    assert blocked >= 30  # "often an obstacle between start and goal"


def test_fixed_start(nav_config):
    env = CarmlNavEnv(reward="r2", fixed_start=True)
    env.reset(seed=0)
    starts = {t.start for t in env.sample_tasks(10)}
    assert starts == {nav_config.start_pose}
    assert len({t.goal for t in env.sample_tasks(10)}) == 10


def test_navtask_pickles(nav_config):
    task = make_task(5, nav_config)
    clone = pickle.loads(pickle.dumps(task))
    assert clone == task and hash(clone) == hash(task) and clone.seed == 5
    np.testing.assert_array_equal(clone.edges, task.edges)


def test_trajectories_are_seeded():
    def run(seed):
        env = gym.make("CarmlNav-v0")
        env.action_space.seed(seed)
        out = [env.reset(seed=seed)[0]]
        for _ in range(200):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            out.append(np.r_[obs, reward])
            if terminated or truncated:
                out.append(env.reset()[0])
        return np.concatenate(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_task_persistence_and_get_task(nav_config):
    env = CarmlNavEnv()
    env.reset(seed=0)
    first = env.get_task()
    env.reset()
    assert env.get_task() != first  # no task set: a fresh training task per reset
    task = env.sample_tasks(1, split="test")[0]
    env.reset_task(task)
    for _ in range(3):
        obs, _ = env.reset()
        assert env.get_task() == task
        np.testing.assert_allclose(obs[129:131], task.start[:2], atol=1e-6)
    env.set_task(None)
    env.reset()
    assert env.get_task() != task
    other = env.sample_tasks(1)[0]
    env.reset(options={"task": other})
    env.reset()
    assert env.get_task() == other


def test_out_of_range_action_is_clipped_and_nan_raises():
    task = NavTask((), (5.0, 5.0, 0.0), (9.0, 9.0, 0.0))
    a, b = CarmlNavEnv(), CarmlNavEnv()
    a.reset(seed=0, options={"task": task})
    b.reset(seed=0, options={"task": task})
    np.testing.assert_array_equal(a.step(np.array([5.0, -7.0]))[0], b.step(np.array([1.0, -1.0]))[0])
    for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]):
        with pytest.raises(ValueError, match="finite"):
            a.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        a.step(np.zeros(3))


def test_invalid_tasks_raise():
    with pytest.raises(ValueError, match="start .* inside obstacle 0"):
        NavTask((box(1, 1, 3, 3),), (2.0, 2.0, 0.0), (8.0, 8.0, 0.0))
    with pytest.raises(ValueError, match="goal .* inside obstacle 1"):
        NavTask((box(1, 1, 2, 2), box(6, 6, 9, 9)), (5.0, 5.0, 0.0), (8.0, 8.0, 0.0))
    with pytest.raises(ValueError, match="not a valid polygon"):
        NavTask((Polygon([(0, 0), (2, 2), (2, 0), (0, 2)]),), (5.0, 5.0, 0.0), (8.0, 8.0, 0.0))
    with pytest.raises(TypeError, match="shapely Polygon"):
        NavTask(([(0, 0), (1, 0), (1, 1)],), (5.0, 5.0, 0.0), (8.0, 8.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        NavTask((), (5.0, np.nan, 0.0), (8.0, 8.0, 0.0))
    env = CarmlNavEnv()
    with pytest.raises(ValueError, match="goal .* outside the arena"):
        env.reset_task(NavTask((), (5.0, 5.0, 0.0), (12.0, 8.0, 0.0)))
    with pytest.raises(ValueError, match="start .* within robot_radius"):
        env.reset(options={"task": NavTask((box(1, 1, 3, 3),), (3.1, 2.0, 0.0), (8.0, 8.0, 0.0))})
    with pytest.raises(TypeError, match="NavTask"):
        env.reset_task("task 3")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lidar_beams": 0}, "lidar_beams must be an integer >= 1"),
        ({"robot_radius": -0.1}, "robot_radius must be > 0"),
        ({"obstacle_size": (20.0, 30.0)}, "cannot fit"),
        ({"n_obstacles": 40}, "cannot fit"),
        ({"lidar_fov": 7.0}, "lidar_fov must be in"),
        ({"n_obstacles": (5, 2)}, "low <= high"),
        ({"obstacle_vertices": (2, 4)}, ">= 3"),
        ({"min_start_goal_dist": 30.0}, "min_start_goal_dist must be below"),
        ({"start_pose": (0.1, 5.0, 0.0)}, "start_pose"),
        ({"obstacle_gap": 0.3}, "robot's diameter"),
    ],
)
def test_impossible_configs_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("CarmlNav-v0", **kwargs)


def test_unknown_kwarg_lists_valid_names():
    with pytest.raises(TypeError, match="unknown CarmlNav argument.*arena_size"):
        CarmlNavEnv(arena=5)
    with pytest.raises(ValueError, match="valid: None, 'human', 'rgb_array'"):
        CarmlNavEnv(render_mode="ascii")
    env = CarmlNavEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="valid splits: train, test"):
        env.sample_tasks(2, split="val")


def test_wrong_action_shape_names_the_shape():
    env = gym.make("CarmlNav-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"2 floats .* shape \(3,\)"):
        env.step(np.zeros(3, dtype=np.float32))
