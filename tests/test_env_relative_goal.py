"""`relative_goal=True`: the goal in the robot's frame, checked against an independent computation."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from vec_equality import step_alongside

from carml_envs import CarmlNavEnv, CarmlNavVecEnv, NavTask

SIZE = 10.0
DIAG = SIZE * math.sqrt(2.0)


def expected_relative_goal(start: tuple, goal: tuple) -> np.ndarray:
    """Independent: rotate the world offset by R(-theta); the bearing from the rotated offset's angle."""
    x, y, theta = start
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, s], [-s, c]])  # R(theta)^T: world frame -> robot frame
    fwd, left = rot @ np.array([goal[0] - x, goal[1] - y])
    bearing = math.atan2(left, fwd)  # the goal's angle seen from the robot, already in [-pi, pi]
    return np.array([fwd, left, bearing])


def random_poses(rng: np.random.Generator, n: int) -> list[tuple[tuple, tuple]]:
    """Random start/goal pairs; a third with the goal (almost) straight behind, bearing near +-pi."""
    pairs = []
    for k in range(n):
        start = (*rng.uniform(1.0, 9.0, 2), rng.uniform(-math.pi, math.pi))
        if k % 3 == 0:  # goal behind the robot, a hair to its left or right
            d = rng.uniform(0.5, 3.0)
            eps = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-9, -3)
            angle = start[2] + math.pi + eps
            gx, gy = start[0] + d * math.cos(angle), start[1] + d * math.sin(angle)
            if not (0.5 < gx < 9.5 and 0.5 < gy < 9.5):
                gx, gy = rng.uniform(1.0, 9.0, 2)
        else:
            gx, gy = rng.uniform(1.0, 9.0, 2)
        pairs.append((start, (gx, gy, rng.uniform(-math.pi, math.pi))))
    return pairs


def wrapped_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@pytest.mark.parametrize("normalize", [False, True])
def test_relative_goal_equals_rotated_world_offset(normalize):
    env = CarmlNavEnv(relative_goal=True, normalize_obs=normalize)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    near_pi = 0
    for start, goal in random_poses(rng, 150):
        obs, _ = env.reset(options={"task": NavTask((), start, goal)})
        assert obs.shape == (135,) and obs.dtype == np.float32
        assert env.observation_space.contains(obs)
        want = expected_relative_goal(start, goal)
        got = obs[132:135].astype(np.float64)
        if normalize:
            got = got * [DIAG, DIAG, math.pi]
        np.testing.assert_allclose(got[:2], want[:2], atol=1e-5)
        assert wrapped_diff(got[2], want[2]) < 1e-5  # +pi and -pi are the same bearing
        assert abs(obs[134]) <= (1 if normalize else np.float32(math.pi))  # float32 rounds up to pi
        # d cos b, d sin b, b: the offsets are consistent with the bearing and the distance
        d = math.hypot(goal[0] - start[0], goal[1] - start[1])
        np.testing.assert_allclose(got[:2], [d * math.cos(got[2]), d * math.sin(got[2])], atol=1e-4)
        near_pi += abs(abs(want[2]) - math.pi) < 1e-3
    assert near_pi >= 30  # the wrap-around at +-pi was exercised


def test_relative_goal_is_the_paper_goal_when_off_and_only_goal_entries_change():
    """Default obs unchanged (world goal pose); relative_goal changes obs[132:135] only."""
    rng = np.random.default_rng(2)
    for normalize in (False, True):
        default, relative = (
            CarmlNavEnv(normalize_obs=normalize),
            CarmlNavEnv(normalize_obs=normalize, relative_goal=True),
        )
        assert default.config.relative_goal is False
        for start, goal in random_poses(rng, 20):
            task = NavTask((), start, goal)
            o_def, _ = default.reset(seed=3, options={"task": task})
            o_rel, _ = relative.reset(seed=3, options={"task": task})
            world = np.array([*start, *goal])
            world[[2, 5]] = (world[[2, 5]] + math.pi) % (2 * math.pi) - math.pi
            if normalize:
                world = world * np.tile([2 / SIZE, 2 / SIZE, 1 / math.pi], 2) + np.tile([-1.0, -1.0, 0.0], 2)
            np.testing.assert_allclose(o_def[129:], world, atol=1e-5)
            np.testing.assert_array_equal(o_def[:132], o_rel[:132])
        # along an episode too, and the rewards and ends are identical
        o_def, _ = default.reset(seed=4)
        o_rel, _ = relative.reset(seed=4)
        for _ in range(60):
            a = rng.uniform(-1, 1, 2).astype(np.float32)
            o_def, r_def, t_def, tr_def, _ = default.step(a)
            o_rel, r_rel, t_rel, tr_rel, _ = relative.step(a)
            np.testing.assert_array_equal(o_def[:132], o_rel[:132])
            assert (r_def, t_def, tr_def) == (r_rel, t_rel, tr_rel)
            if t_def or tr_def:
                break


def test_relative_goal_bounds():
    raw = CarmlNavEnv(relative_goal=True).observation_space
    np.testing.assert_allclose(raw.low[132:], [-DIAG, -DIAG, -math.pi], rtol=1e-6)
    np.testing.assert_allclose(raw.high[132:], [DIAG, DIAG, math.pi], rtol=1e-6)
    np.testing.assert_allclose(raw.low[129:132], [0, 0, -math.pi], rtol=1e-6)  # robot pose unchanged
    norm = CarmlNavEnv(relative_goal=True, normalize_obs=True).observation_space
    np.testing.assert_array_equal(norm.low[129:], -1.0)
    np.testing.assert_array_equal(norm.high[129:], 1.0)
    with pytest.raises(TypeError, match="relative_goal"):
        CarmlNavEnv(relative_goal=1)


@pytest.mark.parametrize("normalize", [False, True])
def test_check_env_with_relative_goal(normalize):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make("CarmlNav-v0", relative_goal=True, normalize_obs=normalize).unwrapped)
        sb3_check_env(CarmlNavEnv(relative_goal=True, normalize_obs=normalize), warn=True)


@pytest.mark.parametrize("normalize", [False, True])
def test_vec_env_equals_single_envs_with_relative_goal(normalize):
    """`CarmlNavVecEnv` (SB3 auto-reset) against single envs with the same seeds and actions."""
    n, seed, kwargs = 4, 21, {"horizon": 30, "relative_goal": True, "normalize_obs": normalize}
    vec = CarmlNavVecEnv(n, **kwargs)
    singles = [CarmlNavEnv(**kwargs) for _ in range(n)]
    vec.seed(seed)
    obs = vec.reset()
    np.testing.assert_array_equal(obs, np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]))
    assert step_alongside(vec, singles, 80, np.random.default_rng(0)) > 0
