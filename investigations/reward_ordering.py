"""Which behaviour each reward pays most for: why the paper's agents learned to crash.

Usage: ``python investigations/reward_ordering.py [--tasks 100]``. Three scripted policies drive every
held-out test task once (one thread, no learning): standing still, full speed straight ahead (it crashes),
and a heading controller that steers toward the goal and ignores obstacles. Under the paper's R1 and R2 a
quick crash scores better than standing still, so a learner that never finds the goal is pulled toward
crashing; the default ``progress`` reward orders them goal-seeking > standing still > crashing.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import carml_envs  # noqa: F401  (registers CarmlNav-v0)

Policy = Callable[[np.ndarray], np.ndarray]
REWARDS = {
    "progress (default)": {},
    "progress, collision_penalty 100 (recipes)": {"collision_penalty": 100.0},
    "r1 (+200 bonus)": {"reward": "r1"},
    "r1, no bonus (exp 1)": {"reward": "r1", "goal_bonus": 0},
    "r2 (exp 3)": {"reward": "r2"},
}


def stand_still(obs: np.ndarray) -> np.ndarray:
    return np.zeros(2, dtype=np.float32)


def full_speed_ahead(obs: np.ndarray) -> np.ndarray:
    return np.array([1.0, 0.0], dtype=np.float32)


def steer_to_goal(obs: np.ndarray) -> np.ndarray:
    """Full speed, steering proportional to the bearing of the goal (world-frame observation)."""
    x, y, theta, gx, gy = obs[129:134]
    bearing = (np.arctan2(gy - y, gx - x) - theta + np.pi) % (2 * np.pi) - np.pi
    return np.array([1.0, np.clip(2.0 * bearing, -1.0, 1.0)], dtype=np.float32)


POLICIES: dict[str, Policy] = {
    "stand still": stand_still,
    "full speed ahead": full_speed_ahead,
    "steer to goal": steer_to_goal,
}


def evaluate(policy: Policy, n_tasks: int, **env_kwargs: object) -> tuple[float, float, float]:
    """Mean return, success rate and collision rate over ``n_tasks`` held-out tasks."""
    env = gym.make("CarmlNav-v0", **env_kwargs)
    env.reset(seed=0)
    returns, successes, collisions = [], 0, 0
    for task in env.unwrapped.sample_tasks(n_tasks, split="test"):
        obs, _ = env.reset(options={"task": task})
        total, done, info = 0.0, False, {}
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        successes += bool(info["is_success"])
        collisions += bool(info["collision"])
    return float(np.mean(returns)), successes / n_tasks, collisions / n_tasks


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tasks", type=int, default=100, help="held-out test tasks per cell")
    args = parser.parse_args()
    print(f"mean return over {args.tasks} held-out tasks (success %, collision %)")
    print(f"{'policy':18s}" + "".join(f"{name:>24s}" for name in REWARDS))
    for policy_name, policy in POLICIES.items():
        cells = []
        for kwargs in REWARDS.values():
            mean, success, collision = evaluate(policy, args.tasks, **kwargs)
            cells.append(f"{mean:8.1f} ({success:4.0%}, {collision:4.0%})")
        print(f"{policy_name:18s}" + "".join(f"{c:>24s}" for c in cells))


if __name__ == "__main__":
    main()
