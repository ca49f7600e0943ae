"""Tasks: `NavTask` (one layout: obstacles, start, goal; and hidden `VehicleDynamics`) and the seeded
layout generator.

A task is fully determined by an integer seed (`make_task`), so a task set is reproducible from a list
of integers. Training seeds lie in [0, 2**31) and test seeds in [2**31, 2**32): the two splits are
disjoint by construction. The generator keeps every obstacle at least ``obstacle_gap`` (> the robot's
diameter) from the walls, from every other obstacle, and beyond ``robot_radius + obstacle_gap`` from the
start and the goal, so the free space is connected and every goal is reachable by the disc.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
import shapely.affinity  # a submodule: shapely 2.0 does not import it with the package
from shapely.geometry import Point, Polygon, box
from shapely.geometry.polygon import orient

from carml_envs.config import NavConfig

SPLITS = {"train": (0, 2**31), "test": (2**31, 2**32)}
"""Split name -> half-open range of task seeds."""


def _pose(name: str, value: object) -> tuple[float, float, float]:
    try:
        pose = tuple(float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a sequence (x, y, theta) of numbers, got {value!r}") from None
    if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
        raise ValueError(f"{name} must be three finite numbers (x, y, theta), got {value!r}")
    return pose  # type: ignore[return-value]


def _convex_pieces(polygon: Polygon) -> list[np.ndarray]:
    """Counter-clockwise vertex arrays of convex pieces whose union is ``polygon``.

    The LIDAR and clearance kernels need convex pieces (a ray's first hit is on a front-facing edge);
    a convex polygon is its own piece, anything else is split by constrained Delaunay triangulation.
    """
    if polygon.interiors or polygon.area < polygon.convex_hull.area * (1 - 1e-9):
        parts = list(shapely.constrained_delaunay_triangles(polygon).geoms)
    else:
        parts = [polygon]
    pieces = []
    for part in parts:
        xy = np.asarray(orient(part, 1.0).exterior.coords)[:-1]
        keep = np.any(xy != np.roll(xy, 1, axis=0), axis=1)  # drop repeated vertices
        pieces.append(xy[keep])
    return pieces


def _edge_arrays(obstacles: tuple[Polygon, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Edges ``[4 (ax, ay, bx, by), P pieces, V edges]`` of the convex pieces and their validity mask.

    Pieces with fewer than V edges are padded by repeating their first edge (harmless to every kernel)
    and the padding is masked out so the LIDAR does not pay for it.
    """
    pieces = [piece for poly in obstacles for piece in _convex_pieces(poly)]
    n_edges = max((len(p) for p in pieces), default=0)
    edges = np.zeros((4, len(pieces), n_edges))
    mask = np.zeros((len(pieces), n_edges), dtype=bool)
    for k, xy in enumerate(pieces):
        n = len(xy)
        a, b = xy, np.roll(xy, -1, axis=0)
        idx = np.arange(n_edges) % n
        idx[n:] = 0
        edges[0, k], edges[1, k] = a[idx, 0], a[idx, 1]
        edges[2, k], edges[3, k] = b[idx, 0], b[idx, 1]
        mask[k, :n] = True
    edges.flags.writeable = False
    mask.flags.writeable = False
    return edges, mask


@dataclass(frozen=True)
class VehicleDynamics:
    """Hidden vehicle parameters of a task (`CarmlNavDynamics-v0`), applied inside the vehicle model:
    the wheels steer ``clip(steer_gain * a[1] * max_steer + steer_offset, +-max_steer)`` (a misaligned
    wheel, a weak or reversed linkage: a negative gain steers right when told left) and the car drives at
    ``speed_gain * a[0] * max_speed`` (a load). The default is the nominal car."""

    steer_offset: float = 0.0
    steer_gain: float = 1.0
    speed_gain: float = 1.0

    def __post_init__(self) -> None:
        for name in ("steer_offset", "steer_gain", "speed_gain"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.steer_gain == 0:
            raise ValueError("steer_gain must be nonzero (a car that cannot steer)")
        if not 0 < self.speed_gain <= 1:
            raise ValueError(
                f"speed_gain must be in (0, 1] (no step may exceed max_speed), got {self.speed_gain}"
            )

    def as_array(self) -> np.ndarray:
        """(steer_offset, steer_gain, speed_gain): what the oracle observes."""
        return np.array([self.steer_offset, self.steer_gain, self.speed_gain])


NOMINAL = VehicleDynamics()


@dataclass(frozen=True)
class NavTask:
    """One navigation task: obstacle polygons, a start pose and a goal pose, each pose (x, y, theta).

    Construction validates what needs no config (types, finite poses, valid polygons, start and goal
    outside every obstacle); `check_task` adds the config-dependent checks (inside the arena, room for
    the robot's disc). ``seed`` records the generator seed when the task came from `make_task`;
    ``dynamics`` the task's hidden vehicle parameters (nominal unless drawn by ``random_dynamics``).
    """

    obstacles: tuple[Polygon, ...]
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    seed: int | None = field(default=None, compare=False)
    dynamics: VehicleDynamics = NOMINAL
    edges: np.ndarray = field(init=False, repr=False, compare=False)
    edge_mask: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.obstacles, Polygon) or not isinstance(self.obstacles, Sequence):
            raise TypeError(f"obstacles must be a sequence of shapely Polygons, got {type(self.obstacles)}")
        obstacles = tuple(self.obstacles)
        for i, poly in enumerate(obstacles):
            if not isinstance(poly, Polygon):
                raise TypeError(f"obstacle {i} must be a shapely Polygon, got {type(poly).__name__}")
            if not poly.is_valid:
                raise ValueError(f"obstacle {i} is not a valid polygon: {shapely.is_valid_reason(poly)}")
            if poly.is_empty or poly.area <= 0:
                raise ValueError(f"obstacle {i} is empty or has zero area")
        start, goal = _pose("start", self.start), _pose("goal", self.goal)
        for name, (x, y, _) in (("start", start), ("goal", goal)):
            for i, poly in enumerate(obstacles):
                if poly.intersects(Point(x, y)):
                    raise ValueError(f"{name} ({x:g}, {y:g}) lies inside obstacle {i}")
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer)
        ):
            raise TypeError(f"seed must be an int or None, got {self.seed!r}")
        if not isinstance(self.dynamics, VehicleDynamics):
            raise TypeError(f"dynamics must be a VehicleDynamics, got {type(self.dynamics).__name__}")
        edges, mask = _edge_arrays(obstacles)
        object.__setattr__(self, "obstacles", obstacles)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "seed", None if self.seed is None else int(self.seed))
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "edge_mask", mask)


def check_task(task: NavTask, config: NavConfig) -> None:
    """Raise ValueError naming the problem if ``task`` does not fit ``config``'s world.

    Both the start and the goal must leave room for the robot's disc: farther than robot_radius from
    every wall and obstacle.
    """
    if not isinstance(task, NavTask):
        raise TypeError(f"task must be a NavTask, got {type(task).__name__}")
    size, r = config.arena_size, config.robot_radius
    for name, (x, y, _) in (("start", task.start), ("goal", task.goal)):
        if not (r < x < size - r and r < y < size - r):
            raise ValueError(
                f"{name} ({x:g}, {y:g}) is outside the arena: the robot's disc (radius {r:g}) must fit in "
                f"[0, {size:g}]^2"
            )
        point = Point(x, y)
        for i, poly in enumerate(task.obstacles):
            if poly.distance(point) <= r:
                raise ValueError(f"{name} ({x:g}, {y:g}) is within robot_radius {r:g} of obstacle {i}")


def _random_shape(rng: np.random.Generator, config: NavConfig) -> Polygon:
    """A random convex obstacle centred on the origin: a rotated box or a jittered regular polygon."""
    size = rng.uniform(*config.obstacle_size)
    if rng.random() < 0.5:
        width, height = size, rng.uniform(config.obstacle_size[0], size)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [width / 2, height / 2]
        angle = rng.uniform(0, math.pi)
    else:
        n = int(rng.integers(config.obstacle_vertices[0], config.obstacle_vertices[1] + 1))
        # Jitter below half a slot keeps the angles sorted, so the polygon stays convex and fat.
        phi = (np.arange(n) + rng.uniform(-0.35, 0.35, n)) * (2 * math.pi / n)
        corners = np.stack([np.cos(phi), np.sin(phi)], axis=1) * (size / 2)
        angle = rng.uniform(0, 2 * math.pi)
    c, s = math.cos(angle), math.sin(angle)
    return Polygon(corners @ np.array([[c, s], [-s, c]]))


def make_task(seed: int, config: NavConfig) -> NavTask:
    """The task of integer ``seed`` under ``config`` (same seed and config, same task).

    Start and goal are uniform in the arena shrunk by ``obstacle_gap`` (the start is ``config.start_pose``
    when ``fixed_start``), at least ``min_start_goal_dist`` apart, headings uniform in [-pi, pi). Then
    ``n_obstacles`` obstacles are placed by rejection sampling (100 tries each; an obstacle that finds no
    room is left out); with probability ``blocking_prob`` the first one is centred on the start-goal
    segment so that the straight path is blocked.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    gap, r, size = config.obstacle_gap, config.robot_radius, config.arena_size
    lo, hi = gap, size - gap
    if config.fixed_start:
        start = config.start_pose
    else:
        start = (rng.uniform(lo, hi), rng.uniform(lo, hi), rng.uniform(-math.pi, math.pi))
    for _ in range(1000):
        gx, gy = rng.uniform(lo, hi, 2)
        if math.hypot(gx - start[0], gy - start[1]) >= config.min_start_goal_dist:
            break
    else:
        raise ValueError(
            f"min_start_goal_dist {config.min_start_goal_dist:g} m is unreachable from start {start[:2]} in "
            f"this arena; choose a smaller one"
        )
    goal = (gx, gy, rng.uniform(-math.pi, math.pi))
    sp, gp = Point(start[:2]), Point(goal[:2])
    inner = box(lo, lo, hi, hi)
    blocking = rng.random() < config.blocking_prob
    placed: list[Polygon] = []
    for k in range(int(rng.integers(config.n_obstacles[0], config.n_obstacles[1] + 1))):
        for attempt in range(100):
            shape = _random_shape(rng, config)
            if k == 0 and blocking and attempt < 50:
                u, w = rng.uniform(0.35, 0.65), rng.uniform(-0.25, 0.25)
                dx, dy = goal[0] - start[0], goal[1] - start[1]
                norm = math.hypot(dx, dy)
                cx = start[0] + u * dx - w * dy / norm
                cy = start[1] + u * dy + w * dx / norm
            else:
                cx, cy = rng.uniform(lo, hi, 2)
            poly = shapely.affinity.translate(shape, cx, cy)
            if (
                inner.contains(poly)
                and poly.distance(sp) > r + gap
                and poly.distance(gp) > r + gap
                and all(poly.distance(other) >= gap for other in placed)
            ):
                placed.append(poly)
                break
    dynamics = draw_dynamics(int(seed), config) if config.random_dynamics else NOMINAL
    return NavTask(tuple(placed), start, goal, seed=int(seed), dynamics=dynamics)


def draw_dynamics(seed: int, config: NavConfig) -> VehicleDynamics:
    """The hidden vehicle parameters of task ``seed`` (`NavConfig`'s ranges), from a generator of their
    own (seeded by (seed, 1)), so that a task's layout, start and goal are those of ``CarmlNav-v0``."""
    rng = np.random.default_rng([int(seed), 1])
    offset = rng.uniform(*config.steer_offset_range)
    gain = rng.uniform(*config.steer_gain_range)
    flip = rng.random() < config.steer_flip_prob
    speed = rng.uniform(*config.speed_gain_range)
    return VehicleDynamics(offset, -gain if flip else gain, speed)


def split_of(seed: int) -> str:
    """The split (``"train"`` or ``"test"``) a task seed belongs to."""
    for name, (lo, hi) in SPLITS.items():
        if lo <= seed < hi:
            return name
    raise ValueError(f"task seed {seed!r} is in no split; valid ranges: {SPLITS}")


def sample_tasks(n: int, split: str, rng: np.random.Generator, config: NavConfig) -> list[NavTask]:
    """``n`` tasks of ``split`` whose seeds are drawn from ``rng``."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    seeds = rng.integers(*SPLITS[split], size=int(n))
    return [make_task(int(s), config) for s in seeds]
