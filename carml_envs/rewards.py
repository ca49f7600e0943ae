"""Reward functions: pure functions over per-env arrays, plus the name registry.

Every reward takes the same keyword arrays (``dist_to_goal``, ``prev_dist_to_goal``, ``clearance``,
``success``, ``collision``, each of shape ``[N]``) and its own scalar parameters, so that the
environment can call any of them the same way and a paper experiment is a choice of name and
parameters, not a fork of the code. ``clearance`` is the distance from the robot's disc to the
nearest obstacle or wall (the paper's d_obs); ``dist_to_goal`` is the centre-to-goal distance
(the paper's d_target).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

# The paper's R1 constants (Section "Reward Functions"): slope of r_target and of the safety-zone
# ramp, and the flat critical-zone penalty.
R1_TARGET_SLOPE = 0.2
R1_SAFETY_SLOPE = 0.2
R1_CRITICAL_PENALTY = 1.5


def progress(
    *,
    dist_to_goal: np.ndarray,
    prev_dist_to_goal: np.ndarray,
    clearance: np.ndarray,
    success: np.ndarray,
    collision: np.ndarray,
    progress_weight: float,
    goal_bonus: float,
    collision_penalty: float,
    step_cost: float,
) -> np.ndarray:
    """The project's default: potential-based progress toward the goal (so shaping cannot create
    reward-hacking loops), a goal bonus, a collision penalty and a small time cost.

    ``r = progress_weight * (prev_dist - dist) + goal_bonus * success - collision_penalty * collision
    - step_cost``. Defaults 25 / 100 / 25 / 0.01: measured with stock TD3 (30k steps, relative_goal and
    normalize_obs, 50 held-out tasks, ``benchmarks/learning_td3.py``) they reach 20% of the goals where
    10 / 50 / 50 / 0.05 reached none; a strong progress signal is what teaches the car to head for the goal.
    """
    del clearance  # progress does not shape on obstacles; the collision penalty does that job
    return (
        progress_weight * (prev_dist_to_goal - dist_to_goal)
        + goal_bonus * success
        - collision_penalty * collision
        - step_cost
    )


def r1(
    *,
    dist_to_goal: np.ndarray,
    prev_dist_to_goal: np.ndarray,
    clearance: np.ndarray,
    success: np.ndarray,
    collision: np.ndarray,
    goal_bonus: float,
    critical_radius: float,
    safety_radius: float,
) -> np.ndarray:
    """The paper's R1 = r_target + r_obstacle.

    r_target = -0.2 d_target (+ goal_bonus when the goal is reached); r_obstacle = -1.5 if
    d_obs < critical_radius, -0.2 (safety_radius - d_obs) if critical_radius <= d_obs < safety_radius,
    else 0. A collision has d_obs <= 0, so it falls in the critical zone.
    """
    del prev_dist_to_goal, collision
    r_target = -R1_TARGET_SLOPE * dist_to_goal + goal_bonus * success
    r_obstacle = np.where(
        clearance < critical_radius,
        -R1_CRITICAL_PENALTY,
        np.where(clearance < safety_radius, -R1_SAFETY_SLOPE * (safety_radius - clearance), 0.0),
    )
    return r_target + r_obstacle


def r2(
    *,
    dist_to_goal: np.ndarray,
    prev_dist_to_goal: np.ndarray,
    clearance: np.ndarray,
    success: np.ndarray,
    collision: np.ndarray,
    goal_bonus: float,
    collision_penalty: float,
    step_cost: float,
) -> np.ndarray:
    """The paper's R2: +goal_bonus (200) on reaching the goal, -collision_penalty (100) on a
    collision, -step_cost (1) otherwise."""
    del dist_to_goal, prev_dist_to_goal, clearance
    return np.where(collision, -collision_penalty, np.where(success, goal_bonus, -step_cost))


@dataclass(frozen=True)
class RewardSpec:
    """A reward function and the defaults of its parameters (the only parameters it accepts)."""

    fn: Callable[..., np.ndarray]
    defaults: MappingProxyType


REWARDS: MappingProxyType = MappingProxyType(
    {
        "progress": RewardSpec(
            progress,
            MappingProxyType(
                {"progress_weight": 25.0, "goal_bonus": 100.0, "collision_penalty": 25.0, "step_cost": 0.01}
            ),
        ),
        "r1": RewardSpec(
            r1, MappingProxyType({"goal_bonus": 200.0, "critical_radius": 0.25, "safety_radius": 0.75})
        ),
        "r2": RewardSpec(
            r2, MappingProxyType({"goal_bonus": 200.0, "collision_penalty": 100.0, "step_cost": 1.0})
        ),
    }
)
"""Reward name -> spec. ``"progress"`` is the default; ``"r1"`` and ``"r2"`` are the paper's."""

REWARD_PARAMETERS = (
    "progress_weight",
    "goal_bonus",
    "collision_penalty",
    "step_cost",
    "critical_radius",
    "safety_radius",
)
"""Every reward parameter name any reward accepts (the config fields that hold them)."""


def get_reward(name: str) -> RewardSpec:
    """Look a reward up by name; an unknown name raises ValueError listing the valid ones."""
    if not isinstance(name, str) or name not in REWARDS:
        raise ValueError(f"unknown reward {name!r}; valid rewards: {', '.join(sorted(REWARDS))}")
    return REWARDS[name]
