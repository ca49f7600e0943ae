"""Vehicle model against numerical integration; collision, success and truncation episodes."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from shapely.geometry import box

from carml_envs import CarmlNavEnv, NavConfig, NavTask
from carml_envs.tasks import VehicleDynamics
from carml_envs.vehicle import bicycle_step


def _drive(env, action, max_steps: int = 400) -> tuple[int, bool, bool, dict]:
    """Repeat ``action`` until the episode ends: (steps taken, terminated, truncated, last info)."""
    for step in range(1, max_steps + 1):
        _, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        if terminated or truncated:
            return step, terminated, truncated, info
    raise AssertionError(f"episode did not end within {max_steps} steps")


def _integrate(pose, v, delta, dt, wheelbase, substeps=20000):
    """Reference: the bicycle ODE by RK4 with many small steps."""
    x, y, th = pose

    def f(state):
        return np.array([v * math.cos(state[2]), v * math.sin(state[2]), v * math.tan(delta) / wheelbase])

    s = np.array([x, y, th], dtype=float)
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(s)
        k2 = f(s + h / 2 * k1)
        k3 = f(s + h / 2 * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


@pytest.mark.parametrize(("v", "delta"), [(1.0, 0.0), (0.7, 0.6), (-0.5, -0.3), (1.0, 1e-9), (0.0, 0.5)])
def test_bicycle_matches_ode(v, delta):
    pose = np.array([[3.0, 4.0, 2.9]])
    ours = bicycle_step(pose, np.array([v]), np.array([delta]), 0.1, 0.3)[0]
    ref = _integrate(pose[0], v, delta, 0.1, 0.3, substeps=200)
    ref[2] = (ref[2] + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_positive_steering_turns_left_and_speed_is_commanded():
    env = CarmlNavEnv()
    task = NavTask((), (5.0, 5.0, 0.0), (9.0, 9.0, 0.0))
    obs, _ = env.reset(seed=0, options={"task": task})
    obs, *_ = env.step(np.array([1.0, 1.0]))
    assert obs[131] > 0 and obs[130] > 5.0  # heading and y increase: a left turn
    obs, *_ = env.step(np.array([0.0, 1.0]))  # zero speed command: no motion, no hidden velocity
    obs2, *_ = env.step(np.array([0.0, -1.0]))
    np.testing.assert_array_equal(obs[129:132], obs2[129:132])


def test_driving_into_obstacle_terminates_with_collision(box_task):
    env = gym.make("CarmlNav-v0")
    env.reset(seed=0, options={"task": box_task})
    step, terminated, truncated, info = _drive(env, [1.0, 0.0])
    # clearance starts at 4.05 - 2 - 0.2 = 1.85 m and shrinks 0.1 m per step
    assert step == 19 and terminated and not truncated
    assert info["collision"] and not info["is_success"]
    assert info["clearance"] == pytest.approx(-0.05, abs=1e-9)


def test_driving_onto_goal_terminates_with_success():
    env = gym.make("CarmlNav-v0")
    env.reset(seed=0, options={"task": NavTask((), (2.0, 5.0, 0.0), (3.05, 5.0, 1.0))})
    step, terminated, _, info = _drive(env, [1.0, 0.0])
    assert step == 8 and terminated and info["is_success"] and not info["collision"]
    assert info["dist_to_goal"] == pytest.approx(0.25)


def test_collision_wins_over_success():
    """Goal 0.25 m from a box face; one diagonal step lands within goal_radius and touches the box."""
    task = NavTask((box(5.0, 4.0, 6.0, 6.0),), (4.75, 5.35, -math.pi / 4), (4.75, 5.0, 0.0))
    env = CarmlNavEnv(reward="r2")
    _, info = env.reset(seed=0, options={"task": task})
    assert info["dist_to_goal"] > 0.3 and info["clearance"] > 0
    _, reward, terminated, _, info = env.step(np.array([1.0, 0.0]))
    assert info["dist_to_goal"] <= 0.3 and info["clearance"] <= 0
    assert terminated and info["collision"] and not info["is_success"] and reward == -100.0


@pytest.mark.parametrize("make", ["registered", "direct"])
def test_horizon_truncates(make):
    env = gym.make("CarmlNav-v0") if make == "registered" else CarmlNavEnv()
    env.reset(seed=0, options={"task": NavTask((), (5.0, 5.0, 0.0), (9.0, 9.0, 0.0))})
    step, terminated, truncated, _ = _drive(env, [0.0, 0.0])
    assert step == 300 and truncated and not terminated


def test_short_horizon_kwarg():
    env = CarmlNavEnv(horizon=5)
    env.reset(seed=0, options={"task": NavTask((), (5.0, 5.0, 0.0), (9.0, 9.0, 0.0))})
    flags = [env.step(np.zeros(2))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_step_shorter_than_radius_is_enforced():
    with pytest.raises(ValueError, match="max_speed \\* dt"):
        NavConfig(max_speed=3.0, dt=0.1)


def _mirrored(task: NavTask, size: float) -> NavTask:
    """The task reflected in y = size / 2, with the car of gain |g| and offset -o."""
    from shapely.affinity import scale

    flip = [scale(p, yfact=-1, origin=(0, size / 2)) for p in task.obstacles]
    d = task.dynamics
    dynamics = VehicleDynamics(-d.steer_offset, abs(d.steer_gain), d.speed_gain)
    (sx, sy, st), (gx, gy, gt) = task.start, task.goal
    return NavTask(tuple(flip), (sx, size - sy, -st), (gx, size - gy, -gt), dynamics=dynamics)


def test_the_oracles_mirror_shows_a_reversed_car_as_the_normal_car_of_the_mirrored_task():
    """carml_envs.mirrored_car: a car with a reversed linkage, driven by some actions, sees (through the
    mirror) what the normal car of the mirrored task sees driven by the same actions; its rewards are
    the same too. The reference is the env itself on the reflected layout, not the mirror's formulas."""
    import torch as th

    from carml_envs.mirrored_car import MirroredCarFeatures

    kwargs = dict(normalize_obs=True, relative_goal=True, observe_task=True)
    reversed_env = gym.make("CarmlNavDynamics-v0", **kwargs).unwrapped
    task = next(t for t in reversed_env.sample_tasks(20) if t.dynamics.steer_gain < 0)
    mirrored_env = gym.make("CarmlNavDynamics-v0", **kwargs).unwrapped
    features = MirroredCarFeatures(reversed_env.observation_space)
    reversed_env.reset_task(task)
    mirrored_env.reset_task(_mirrored(task, reversed_env.config.arena_size))
    obs, _ = reversed_env.reset(seed=0)
    reference, _ = mirrored_env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 2)).astype(np.float32)
    driven = 0
    for action in actions:
        driven += 1
        seen = features(th.as_tensor(obs[None]))[0].numpy()
        np.testing.assert_allclose(seen, reference, rtol=0, atol=1e-5)
        obs, reward, terminated, truncated, _ = reversed_env.step(action)
        reference, mirrored_reward, *ends, _ = mirrored_env.step(action)
        assert reward == pytest.approx(mirrored_reward, abs=1e-6) and [terminated, truncated] == ends
        if terminated or truncated:
            break
    assert driven >= 10  # the comparison covered some driving
    normal = next(t for t in reversed_env.sample_tasks(20) if t.dynamics.steer_gain > 0)
    reversed_env.reset_task(normal)
    obs, _ = reversed_env.reset(seed=0)
    np.testing.assert_array_equal(features(th.as_tensor(obs[None]))[0].numpy(), obs)  # a normal car as is
