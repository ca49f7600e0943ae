"""`NavConfig`: every constant of the CarmlNav world in one validated, frozen dataclass.

Environment kwargs (``gym.make("CarmlNav-v0", **kwargs)``) are exactly these fields, so the paper's
experiments are kwargs: exp 1 ``reward="r1", goal_bonus=0``; exp 2 ``reward="r1", goal_bonus=200,
critical_radius=1.0, safety_radius=2.0``; exp 3 ``reward="r2", fixed_start=True``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from carml_envs.rewards import REWARD_PARAMETERS, get_reward


def _pair(name: str, value: object, kind: type) -> tuple:
    """Accept a scalar or a (low, high) pair; return an ordered pair of ``kind``."""
    pair = (value, value) if isinstance(value, int | float) else tuple(value)  # type: ignore[arg-type]
    if len(pair) != 2 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pair):
        raise ValueError(f"{name} must be a number or a (low, high) pair of numbers, got {value!r}")
    if kind is int and not all(float(v).is_integer() for v in pair):
        raise ValueError(f"{name} must hold integers, got {value!r}")
    low, high = kind(pair[0]), kind(pair[1])
    if low > high:
        raise ValueError(f"{name} must satisfy low <= high, got {value!r}")
    return (low, high)


@dataclass(frozen=True)
class NavConfig:
    """Constants of one CarmlNav world (SI units, radians).

    Geometry and sensing:
        arena_size: side of the square arena [0, arena_size]^2 (m); its walls are obstacles.
        lidar_beams, lidar_fov, lidar_range: 129 beams over 180 deg (pi rad), ranges clipped at 5 m.
        robot_radius: the robot is a disc (m). goal_radius: success when the centre is this close (m).
    Vehicle (kinematic bicycle, see `carml_envs.vehicle`):
        dt (s), max_speed (m/s; abs(a[0]) = 1 commands it), max_steer (rad), wheelbase (m).
        max_speed * dt must stay below robot_radius so that one step cannot tunnel through an obstacle.
    Episodes:
        horizon: steps before truncation. fixed_start: every task starts at ``start_pose`` (the paper's
        experiment 3) instead of a sampled start. normalize_obs: fixed observation scaling (see
        `CarmlNavEnv`). relative_goal: obs[132:135] hold the goal in the robot's frame (forward offset,
        leftward offset, bearing) instead of its world pose; off by default (the paper's observation).
    Layout generator (see `carml_envs.tasks.make_task`):
        n_obstacles: (min, max) count; obstacle_size: (min, max) extent (m) of a box side or of a
        polygon's circumscribed diameter; obstacle_vertices: (min, max) vertex count of the random
        convex polygons; obstacle_gap: free gap kept between obstacles, walls, start and goal (m), at
        more than the robot's diameter so every goal is reachable; min_start_goal_dist (m); blocking_prob:
        chance that the first obstacle sits on the start-goal segment.

    Reward (see `carml_envs.rewards`): ``reward`` names the function; its parameters default to the
    function's own defaults when left as None, and a parameter the function does not take is an error.

    Hidden-task families (``CarmlNavHiddenGoal-v0``, ``CarmlNavDynamics-v0``):
        hide_goal: the goal entries of the observation (obs[132:135]) are 0, a constant; the reward still
        depends on the goal, so only experience reveals it. random_dynamics: each sampled task also draws
        hidden vehicle parameters (`carml_envs.tasks.VehicleDynamics`): a steering offset uniform in
        ``steer_offset_range`` (rad), a steering gain uniform in ``steer_gain_range`` whose sign flips with
        probability ``steer_flip_prob`` (a reversed linkage), and a speed gain uniform in
        ``speed_gain_range`` (at most 1, so a step stays shorter than the robot's radius). A task's
        dynamics act in any env; these fields only say how tasks are drawn. observe_task: the hidden
        quantities are appended to the observation (the oracle): the goal's three goal entries with
        ``hide_goal``, then (steer_offset, steer_gain, speed_gain) with ``random_dynamics``.
    """

    arena_size: float = 10.0
    lidar_beams: int = 129
    lidar_fov: float = math.pi
    lidar_range: float = 5.0
    robot_radius: float = 0.2
    goal_radius: float = 0.3
    dt: float = 0.1
    horizon: int = 300
    max_speed: float = 1.0
    max_steer: float = 0.6
    wheelbase: float = 0.3
    fixed_start: bool = False
    start_pose: tuple[float, float, float] = (1.0, 1.0, math.pi / 4)
    normalize_obs: bool = False
    relative_goal: bool = False
    n_obstacles: tuple[int, int] = (3, 6)
    obstacle_size: tuple[float, float] = (0.6, 1.6)
    obstacle_vertices: tuple[int, int] = (3, 6)
    obstacle_gap: float = 0.6
    min_start_goal_dist: float = 4.0
    blocking_prob: float = 0.75
    reward: str = "progress"
    progress_weight: float | None = None
    goal_bonus: float | None = None
    collision_penalty: float | None = None
    step_cost: float | None = None
    critical_radius: float | None = None
    safety_radius: float | None = None
    hide_goal: bool = False
    random_dynamics: bool = False
    steer_offset_range: tuple[float, float] = (-0.15, 0.15)
    steer_gain_range: tuple[float, float] = (0.5, 1.0)
    steer_flip_prob: float = 0.5
    speed_gain_range: tuple[float, float] = (0.5, 1.0)
    observe_task: bool = False

    def __post_init__(self) -> None:
        for name in ("fixed_start", "normalize_obs", "relative_goal", "hide_goal", "random_dynamics"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("lidar_beams", "horizon"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        positive: tuple[str, ...] = (
            "arena_size",
            "lidar_fov",
            "lidar_range",
            "robot_radius",
            "goal_radius",
            "dt",
            "max_speed",
        )
        positive += ("max_steer", "wheelbase", "obstacle_gap", "min_start_goal_dist")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            if value <= 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.lidar_fov > 2 * math.pi:
            raise ValueError(f"lidar_fov must be in (0, 2*pi] radians, got {self.lidar_fov!r}")
        if self.max_steer >= math.pi / 2:
            raise ValueError(f"max_steer must be in (0, pi/2) radians, got {self.max_steer!r}")
        if self.max_speed * self.dt >= self.robot_radius:
            raise ValueError(
                f"max_speed * dt ({self.max_speed * self.dt:g} m per step) must be below robot_radius "
                f"({self.robot_radius:g} m) so that a step cannot pass through an obstacle"
            )
        if not 0 <= self.blocking_prob <= 1:
            raise ValueError(f"blocking_prob must be in [0, 1], got {self.blocking_prob!r}")
        if self.obstacle_gap <= 2 * self.robot_radius:
            raise ValueError(
                f"obstacle_gap ({self.obstacle_gap:g}) must exceed the robot's diameter "
                f"({2 * self.robot_radius:g}) so that every goal stays reachable"
            )
        self._check_layout()
        self._check_start_pose()
        self._resolve_reward()
        self._check_hidden_task()

    def _check_hidden_task(self) -> None:
        if not isinstance(self.observe_task, bool):
            raise TypeError(f"observe_task must be a bool, got {self.observe_task!r}")
        if self.observe_task and not (self.hide_goal or self.random_dynamics):
            raise ValueError(
                "observe_task=True appends the hidden task quantities, but nothing is hidden: "
                "set hide_goal=True or random_dynamics=True"
            )
        offset = _pair("steer_offset_range", self.steer_offset_range, float)
        gain = _pair("steer_gain_range", self.steer_gain_range, float)
        speed = _pair("speed_gain_range", self.speed_gain_range, float)
        if max(abs(offset[0]), abs(offset[1])) >= self.max_steer:
            raise ValueError(
                f"steer_offset_range must lie within (-max_steer, max_steer) = (-{self.max_steer:g}, "
                f"{self.max_steer:g}), got {self.steer_offset_range!r}"
            )
        if gain[0] <= 0:
            raise ValueError(f"steer_gain_range must be > 0 (steer_flip_prob flips the sign), got {gain!r}")
        if not (speed[0] > 0 and speed[1] <= 1):
            raise ValueError(
                f"speed_gain_range must lie in (0, 1] (a faster car could pass through an obstacle in one "
                f"step), got {self.speed_gain_range!r}"
            )
        flip = self.steer_flip_prob
        if isinstance(flip, bool) or not isinstance(flip, int | float) or not 0 <= flip <= 1:
            raise ValueError(f"steer_flip_prob must be in [0, 1], got {flip!r}")
        object.__setattr__(self, "steer_offset_range", offset)
        object.__setattr__(self, "steer_gain_range", gain)
        object.__setattr__(self, "speed_gain_range", speed)
        object.__setattr__(self, "steer_flip_prob", float(flip))

    @property
    def task_obs_dim(self) -> int:
        """How many hidden-task entries ``observe_task`` appends (0 without it)."""
        if not self.observe_task:
            return 0
        return 3 * self.hide_goal + 3 * self.random_dynamics

    def _check_layout(self) -> None:
        n_lo, n_hi = _pair("n_obstacles", self.n_obstacles, int)
        s_lo, s_hi = _pair("obstacle_size", self.obstacle_size, float)
        v_lo, v_hi = _pair("obstacle_vertices", self.obstacle_vertices, int)
        if n_lo < 0:
            raise ValueError(f"n_obstacles must be >= 0, got {self.n_obstacles!r}")
        if s_lo <= 0:
            raise ValueError(f"obstacle_size must be > 0, got {self.obstacle_size!r}")
        if v_lo < 3:
            raise ValueError(f"obstacle_vertices must be >= 3 (a triangle), got {self.obstacle_vertices!r}")
        room = self.arena_size - 2 * self.obstacle_gap
        if s_hi > room:
            raise ValueError(
                f"obstacle_size up to {s_hi:g} m cannot fit: obstacles must fit in "
                f"arena_size - 2*obstacle_gap = {room:g} m"
            )
        # Each obstacle claims roughly (size + gap)^2 of floor; beyond half the arena, placement fails.
        claimed = n_hi * (s_hi + self.obstacle_gap) ** 2
        if claimed > 0.5 * self.arena_size**2:
            raise ValueError(
                f"{n_hi} obstacles of size {s_hi:g} m with gap {self.obstacle_gap:g} m cannot fit in a "
                f"{self.arena_size:g} m arena: need n_obstacles_max * (size_max + gap)^2 <= "
                f"0.5 * arena_size^2 = {0.5 * self.arena_size**2:g}"
            )
        reachable = (self.arena_size - 2 * self.obstacle_gap) * math.sqrt(2)
        if self.min_start_goal_dist >= reachable:
            raise ValueError(
                f"min_start_goal_dist must be below {reachable:g} m (the diagonal of the arena shrunk by "
                f"obstacle_gap), got {self.min_start_goal_dist!r}"
            )
        object.__setattr__(self, "n_obstacles", (n_lo, n_hi))
        object.__setattr__(self, "obstacle_size", (s_lo, s_hi))
        object.__setattr__(self, "obstacle_vertices", (v_lo, v_hi))

    def _check_start_pose(self) -> None:
        pose = tuple(self.start_pose)
        if len(pose) != 3 or not all(isinstance(v, int | float) and math.isfinite(v) for v in pose):
            raise ValueError(
                f"start_pose must be three finite numbers (x, y, theta), got {self.start_pose!r}"
            )
        x, y, _ = pose
        lo, hi = self.obstacle_gap, self.arena_size - self.obstacle_gap
        if not (lo <= x <= hi and lo <= y <= hi):
            raise ValueError(f"start_pose (x, y) must lie in [{lo:g}, {hi:g}]^2, got {self.start_pose!r}")
        object.__setattr__(self, "start_pose", tuple(float(v) for v in pose))

    def _resolve_reward(self) -> None:
        spec = get_reward(self.reward)
        for name in REWARD_PARAMETERS:
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, spec.defaults.get(name))
                continue
            if name not in spec.defaults:
                raise ValueError(
                    f"reward {self.reward!r} takes no parameter {name!r}; its parameters are "
                    f"{', '.join(spec.defaults)}"
                )
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.reward == "r1":
            # r1 declares both radii, so the loop above has made each a float.
            assert self.critical_radius is not None and self.safety_radius is not None
            if not 0 <= self.critical_radius <= self.safety_radius:
                raise ValueError(
                    f"r1 needs 0 <= critical_radius <= safety_radius, got {self.critical_radius!r}, "
                    f"{self.safety_radius!r}"
                )

    @property
    def position_slice(self) -> slice:
        """Where the robot's (x, y) sits in an observation: right after the LIDAR ranges."""
        return slice(self.lidar_beams, self.lidar_beams + 2)

    @property
    def reward_params(self) -> dict[str, float]:
        """The resolved parameters of the chosen reward function."""
        return {name: getattr(self, name) for name in get_reward(self.reward).defaults}

    @classmethod
    def from_kwargs(cls, **kwargs: object) -> NavConfig:
        """Build from env kwargs; an unknown name raises TypeError listing the valid ones."""
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise TypeError(f"unknown CarmlNav argument(s) {', '.join(unknown)}; valid: {', '.join(valid)}")
        return cls(**kwargs)  # type: ignore[arg-type]
