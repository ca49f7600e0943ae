"""The numpy LIDAR and clearance against an independent shapely ray cast."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from carml_envs import NavConfig, NavTask, make_task
from carml_envs.batch import NavBatch
from carml_envs.lidar import beam_offsets


def _scan(batch: NavBatch, task: NavTask, pose) -> np.ndarray:
    batch.load(0, task)
    batch.pose[0] = pose
    batch.observe(np.array([0]))
    return batch.ranges[0].copy()


def _free_poses(task: NavTask, config: NavConfig, rng: np.random.Generator, n: int) -> list[tuple]:
    poses = []
    r = config.robot_radius
    while len(poses) < n:
        x, y = rng.uniform(r, config.arena_size - r, 2)
        if all(p.distance(Point(x, y)) > r for p in task.obstacles):
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    return poses


def test_beam_layout_matches_contract(nav_config):
    off = beam_offsets(nav_config.lidar_beams, nav_config.lidar_fov)
    assert off.shape == (129,)
    assert off[0] == pytest.approx(-math.pi / 2) and off[64] == 0 and off[128] == pytest.approx(math.pi / 2)


def test_lidar_matches_shapely_on_random_tasks(nav_config, shapely_reference):
    scan_ref, _ = shapely_reference
    rng = np.random.default_rng(0)
    batch = NavBatch(1, nav_config)
    worst = 0.0
    for seed in range(12):
        task = make_task(seed, nav_config)
        for pose in _free_poses(task, nav_config, rng, 6):
            ours = _scan(batch, task, pose)
            worst = max(worst, np.abs(ours - scan_ref(task, pose, nav_config, batch.offsets)).max())
    assert worst < 1e-6


def test_lidar_close_to_obstacles_and_short_range(shapely_reference):
    """Poses hugging obstacle edges; a 1.5 m range so that many beams hit nothing."""
    scan_ref, _ = shapely_reference
    config = NavConfig(lidar_range=1.5)
    rng = np.random.default_rng(1)
    batch = NavBatch(1, config)
    nothing = 0
    for seed in range(6):
        task = make_task(seed, config)
        for poly in task.obstacles:
            ring = poly.exterior
            for u in rng.uniform(0, ring.length, 3):
                p = ring.interpolate(u)
                nearest = np.array(p.coords[0]) - np.array(poly.centroid.coords[0])
                xy = np.array(p.coords[0]) + nearest / np.linalg.norm(nearest) * (config.robot_radius + 1e-3)
                if Point(xy).distance(poly) <= config.robot_radius:
                    continue
                pose = (xy[0], xy[1], rng.uniform(-math.pi, math.pi))
                ref = scan_ref(task, pose, config, batch.offsets)
                nothing += int((ref == config.lidar_range).sum())
                np.testing.assert_allclose(_scan(batch, task, pose), ref, rtol=0, atol=1e-6)
    assert nothing > 100  # the test really covers beams that hit nothing


def test_lidar_grazing_and_through_corners(nav_config, shapely_reference):
    """Beams aimed exactly at vertices (entering the obstacle) and 1e-7 rad to either side of any vertex."""
    scan_ref, _ = shapely_reference
    rng = np.random.default_rng(2)
    batch = NavBatch(1, nav_config)
    checked = 0
    for seed in range(8):
        task = make_task(seed, nav_config)
        for x, y, _ in _free_poses(task, nav_config, rng, 3):
            for poly in task.obstacles:
                for vx, vy in list(poly.exterior.coords)[:-1]:
                    if math.hypot(vx - x, vy - y) > nav_config.lidar_range - 0.1:
                        continue
                    aim = math.atan2(vy - y, vx - x)
                    beyond = Point(vx + 1e-6 * math.cos(aim), vy + 1e-6 * math.sin(aim))
                    deltas = (-1e-7, 1e-7, 0.0) if poly.contains(beyond) else (-1e-7, 1e-7)
                    for delta in deltas:
                        pose = (x, y, aim + delta)  # beam 64 looks straight ahead
                        ours = _scan(batch, task, pose)
                        ref = scan_ref(task, pose, nav_config, batch.offsets)
                        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-6)
                        checked += 1
    assert checked > 100


def test_lidar_full_circle_and_non_convex_obstacle(shapely_reference):
    """A 360-degree, 37-beam LIDAR (no behind-culling) around a non-convex L-shaped obstacle."""
    scan_ref, _ = shapely_reference
    config = NavConfig(lidar_fov=2 * math.pi, lidar_beams=37)
    ell = Polygon([(3, 3), (7, 3), (7, 4), (4, 4), (4, 7), (3, 7)])
    task = NavTask((ell,), (5.0, 5.5, 0.0), (8.0, 8.0, 0.0))
    batch = NavBatch(1, config)
    rng = np.random.default_rng(3)
    for pose in _free_poses(task, config, rng, 30):
        np.testing.assert_allclose(
            _scan(batch, task, pose), scan_ref(task, pose, config, batch.offsets), atol=1e-6
        )


def test_clearance_matches_shapely(nav_config, shapely_reference):
    _, clearance_ref = shapely_reference
    rng = np.random.default_rng(4)
    batch = NavBatch(1, nav_config)
    for seed in range(10):
        task = make_task(seed, nav_config)
        batch.load(0, task)
        for _ in range(20):
            # anywhere, including overlapping and inside obstacles (a hand-made state)
            x, y = rng.uniform(0.05, nav_config.arena_size - 0.05, 2)
            batch.pose[0] = (x, y, 0.0)
            _, clear = batch.observe(np.array([0]))
            assert clear[0] == pytest.approx(clearance_ref(task, (x, y), nav_config), abs=1e-9)
