"""Shared fixtures: shapely reference geometry for the env tests, independent of the numpy kernels, and
SB3's logger folders kept inside pytest's temporary directory."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, box

from carml_envs import NavConfig, NavTask


def shapely_scan(
    task: NavTask, pose: tuple[float, float, float], config: NavConfig, offsets: np.ndarray
) -> np.ndarray:
    """Naive reference LIDAR: one LineString per beam intersected with the obstacle and wall boundaries."""
    x, y, theta = pose
    boundary = shapely.union_all(
        [p.boundary for p in task.obstacles] + [box(0, 0, config.arena_size, config.arena_size).boundary]
    )
    reach = config.lidar_range
    beams = [
        LineString([(x, y), (x + reach * math.cos(theta + b), y + reach * math.sin(theta + b))])
        for b in offsets
    ]
    hits = shapely.intersection(np.array(beams, dtype=object), boundary)
    dist = shapely.distance(Point(x, y), hits)
    return np.where(shapely.is_empty(hits), reach, np.minimum(dist, reach))


def shapely_clearance(task: NavTask, xy: tuple[float, float], config: NavConfig) -> float:
    """Reference clearance: shapely distance to obstacles and walls minus the radius, negated inside."""
    pt = Point(xy)
    walls = box(0, 0, config.arena_size, config.arena_size).boundary
    dists = [walls.distance(pt)] + [p.exterior.distance(pt) for p in task.obstacles]
    inside = any(p.contains(pt) for p in task.obstacles)
    return (-min(dists) if inside else min(dists)) - config.robot_radius


@pytest.fixture(scope="session")
def nav_config() -> NavConfig:
    return NavConfig()


@pytest.fixture
def box_task() -> NavTask:
    """One 1 m x 2 m box at x in [4.05, 5.05], y in [4, 6]; start (2, 5) facing it, goal behind it."""
    return NavTask((box(4.05, 4.0, 5.05, 6.0),), (2.0, 5.0, 0.0), (8.0, 5.0, 0.0))


@pytest.fixture(scope="session")
def shapely_reference():
    """The shapely reference functions (scan, clearance)."""
    return shapely_scan, shapely_clearance


@pytest.fixture(scope="session", autouse=True)
def sb3_logs_in_pytest_tmp(tmp_path_factory):
    """SB3 makes an ``SB3-<date>`` folder in the system temp dir for every logger it configures without a
    folder; ``SB3_LOGDIR`` puts them under pytest's own (pruned) temporary directory, subprocesses too."""
    import os

    before = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    yield
    if before is None:
        os.environ.pop("SB3_LOGDIR")
    else:
        os.environ["SB3_LOGDIR"] = before
