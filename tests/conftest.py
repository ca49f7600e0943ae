"""Shared fixtures: shapely reference geometry for the env tests, independent of the numpy kernels; and
every temporary file of the code under test kept inside pytest's temporary directory."""

from __future__ import annotations

import math
import os
import tempfile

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


# Temporary files of the code under test, the variables that send them to pytest's temporary directory.
_TEMP_VARIABLES = ("TMPDIR", "SB3_LOGDIR")
_saved_environment: dict[str, str | None] = {}


@pytest.hookimpl(trylast=True)
def pytest_configure(config: pytest.Config) -> None:
    """Everything the code under test writes to the system temp dir goes under pytest's own (pruned)
    temporary directory instead: SB3's ``SB3-<date>`` logger folders (``SB3_LOGDIR``), torchrun's
    ``torchelastic_*`` folders, torch's ``torchinductor_<user>`` cache (made when an optimizer imports
    ``torch._dynamo``) and multiprocessing's ``pymp-*`` (``TMPDIR``, read by ``tempfile``). Set before
    collection, so that test modules that copy ``os.environ`` at import pass it to their subprocesses;
    ``trylast`` because pytest's tmpdir plugin makes its factory in its own ``pytest_configure``.
    ``tests/test_no_litter.py`` checks it."""
    factory = config._tmp_path_factory  # the tmp_path_factory fixture's object, before any fixture runs
    system_tmp = factory.mktemp("system_tmp", numbered=False)
    sb3_logs = factory.mktemp("sb3_logs", numbered=False)
    for name, value in zip(_TEMP_VARIABLES, (system_tmp, sb3_logs), strict=True):
        _saved_environment[name] = os.environ.get(name)
        os.environ[name] = str(value)
    tempfile.tempdir = None  # gettempdir() reads TMPDIR again


def pytest_unconfigure(config: pytest.Config) -> None:
    for name, value in _saved_environment.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    _saved_environment.clear()
    tempfile.tempdir = None
