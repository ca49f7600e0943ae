"""Reward functions against the paper's formulas, in constructed situations of the real env."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import box

from carml_envs import CarmlNavEnv, NavConfig, NavTask
from carml_envs.rewards import REWARDS, get_reward


def paper_r1(
    d_target: float, d_obs: float, reached: bool, bonus: float, critical: float, safety: float
) -> float:
    """R1 transcribed from the paper (scalar, if/else)."""
    r_target = -0.2 * d_target + (bonus if reached else 0.0)
    if d_obs < critical:
        r_obstacle = -1.5
    elif d_obs < safety:
        r_obstacle = -0.2 * (safety - d_obs)
    else:
        r_obstacle = 0.0
    return r_target + r_obstacle


def paper_r2(reached: bool, collided: bool) -> float:
    return -100.0 if collided else (200.0 if reached else -1.0)


WALL = box(5.0, 0.5, 5.5, 9.5)  # a tall wall to the robot's right, at x >= 5


def _standing_still(config_kwargs: dict, x: float) -> tuple[float, dict]:
    """Reward and info of one zero-speed step with the robot centre at (x, 5), the box at x = 5."""
    task = NavTask((WALL,), (x, 5.0, np.pi / 2), (2.0, 2.0, 0.0))
    env = CarmlNavEnv(**config_kwargs)
    env.reset(seed=0, options={"task": task})
    _, reward, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    return reward, info


@pytest.mark.parametrize(
    ("kwargs", "critical", "safety"),
    [({}, 0.25, 0.75), ({"critical_radius": 1.0, "safety_radius": 2.0}, 1.0, 2.0)],
    ids=["paper-zones", "exp2-zones"],
)
@pytest.mark.parametrize("bonus", [0.0, 200.0])
def test_r1_in_every_zone(kwargs, critical, safety, bonus):
    for clearance in (0.1, 0.3, 0.6, 0.9, 1.5, 2.2):
        x = 5.0 - 0.2 - clearance
        reward, info = _standing_still({"reward": "r1", "goal_bonus": bonus, **kwargs}, x)
        assert info["clearance"] == pytest.approx(clearance, abs=1e-9)
        assert info["dist_to_goal"] == pytest.approx(np.hypot(x - 2.0, 3.0))
        expected = paper_r1(info["dist_to_goal"], info["clearance"], False, bonus, critical, safety)
        assert reward == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(("critical", "safety"), [(0.25, 0.75), (1.0, 2.0)])
def test_r1_zone_boundaries_follow_the_paper(critical, safety):
    """At exactly d_obs = critical the safety zone applies (-0.2 (safety - d)), at d_obs = safety none."""
    clearance = np.array([critical - 1e-9, critical, safety - 1e-9, safety])
    reward = REWARDS["r1"].fn(
        dist_to_goal=np.full(4, 3.0),
        prev_dist_to_goal=np.full(4, 3.0),
        clearance=clearance,
        success=np.zeros(4, dtype=bool),
        collision=np.zeros(4, dtype=bool),
        goal_bonus=200.0,
        critical_radius=critical,
        safety_radius=safety,
    )
    expected = [paper_r1(3.0, d, False, 200.0, critical, safety) for d in clearance]
    np.testing.assert_allclose(reward, expected, rtol=0, atol=1e-12)
    assert reward[1] == pytest.approx(-0.6 - 0.2 * (safety - critical))  # not the critical -1.5


@pytest.mark.parametrize("bonus", [0.0, 200.0])
def test_r1_goal_bonus_paid_on_arrival(bonus):
    task = NavTask((), (2.0, 5.0, 0.0), (2.85, 5.0, 0.0))
    env = CarmlNavEnv(reward="r1", goal_bonus=bonus)
    env.reset(seed=0, options={"task": task})
    rewards = []
    for _ in range(20):
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        rewards.append(reward)
        if terminated:
            break
    assert info["is_success"] and len(rewards) == 6  # 0.85 m -> 0.25 m after 6 steps of 0.1 m
    assert rewards[-1] == pytest.approx(
        paper_r1(info["dist_to_goal"], info["clearance"], True, bonus, 0.25, 0.75)
    )
    assert rewards[0] == pytest.approx(paper_r1(0.75, 1.8, False, bonus, 0.25, 0.75))


def test_r2_goal_collision_and_step(box_task):
    env = CarmlNavEnv(reward="r2")
    env.reset(seed=0, options={"task": box_task})
    rewards, info = [], {}
    terminated = False
    while not terminated:
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        rewards.append(reward)
    assert info["collision"]
    assert rewards == [paper_r2(False, False)] * (len(rewards) - 1) + [paper_r2(False, True)]
    goal_task = NavTask((), (2.0, 5.0, 0.0), (2.55, 5.0, 0.0))
    env.reset(options={"task": goal_task})
    rewards = [env.step(np.array([1.0, 0.0]))[1] for _ in range(3)]
    assert rewards == [-1.0, -1.0, 200.0]


def test_progress_reward_is_potential_based():
    """The default pays progress: its return telescopes to 25 * (d_0 - d_T) + bonus - time cost."""
    task = NavTask((), (2.0, 5.0, 0.0), (6.0, 7.0, 0.0))
    env = CarmlNavEnv()
    _, info0 = env.reset(seed=0, options={"task": task})
    rng = np.random.default_rng(0)
    total, steps = 0.0, 0
    for _ in range(40):
        _, reward, terminated, _, info = env.step(rng.uniform(-1, 1, 2))
        total += reward
        steps += 1
        if terminated:
            break
    expected = 25.0 * (info0["dist_to_goal"] - info["dist_to_goal"]) - 0.01 * steps
    expected += 100.0 * info["is_success"] - 25.0 * info["collision"]
    assert total == pytest.approx(expected, abs=1e-9)


def test_reward_functions_over_arrays():
    d = np.array([3.0, 1.0, 0.2, 2.0])
    clear = np.array([0.8, 0.5, 0.1, -0.05])
    success = np.array([False, False, True, False])
    collision = np.array([False, False, False, True])
    args = {
        "dist_to_goal": d,
        "prev_dist_to_goal": d + 0.1,
        "clearance": clear,
        "success": success,
        "collision": collision,
    }
    r1 = get_reward("r1").fn(**args, goal_bonus=200.0, critical_radius=0.25, safety_radius=0.75)
    expected = [paper_r1(*v, 200.0, 0.25, 0.75) for v in zip(d, clear, success, strict=True)]
    np.testing.assert_allclose(r1, expected)
    r2 = get_reward("r2").fn(**args, goal_bonus=200.0, collision_penalty=100.0, step_cost=1.0)
    np.testing.assert_array_equal(r2, [paper_r2(s, c) for s, c in zip(success, collision, strict=True)])


def test_reward_registry_and_config_errors():
    assert set(REWARDS) == {"progress", "r1", "r2"}
    assert NavConfig().reward == "progress"
    with pytest.raises(ValueError, match="progress, r1, r2"):
        NavConfig(reward="r3")
    with pytest.raises(ValueError, match="takes no parameter 'critical_radius'"):
        NavConfig(reward="r2", critical_radius=1.0)
    with pytest.raises(ValueError, match="critical_radius <= safety_radius"):
        NavConfig(reward="r1", critical_radius=2.0, safety_radius=1.0)
    exp2 = NavConfig(reward="r1", goal_bonus=200, critical_radius=1.0, safety_radius=2.0)
    assert exp2.reward_params == {"goal_bonus": 200.0, "critical_radius": 1.0, "safety_radius": 2.0}
    assert NavConfig(reward="r1").reward_params == {
        "goal_bonus": 200.0,
        "critical_radius": 0.25,
        "safety_radius": 0.75,
    }
