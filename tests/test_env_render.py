"""Rendering: frame content and episode videos."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image
from shapely.geometry import box

from carml_envs import CarmlNavVecEnv, NavTask
from carml_envs.rendering import record_episode, save_video


def _pixel(frame: np.ndarray, x: float, y: float, size: float = 10.0) -> np.ndarray:
    h, w, _ = frame.shape
    return frame[int((1 - y / size) * (h - 1)), int(x / size * (w - 1))]


def test_rgb_array_colours_match_the_world():
    task = NavTask((box(6.0, 6.0, 8.0, 8.0),), (2.0, 2.0, -2.5), (3.0, 8.0, 0.0))
    env = gym.make("CarmlNav-v0", render_mode="rgb_array")
    env.reset(seed=0, options={"task": task})
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    robot = _pixel(frame, 2.08, 2.06)  # beside the heading line
    goal, obstacle = _pixel(frame, 3.0, 8.0), _pixel(frame, 7.0, 7.0)
    assert robot[1] > 100 and robot[0] < 50 and robot[2] < 50  # green
    assert goal[0] > 200 and goal[1] < 50 and goal[2] < 50  # red
    assert obstacle[0] == obstacle[1] == obstacle[2] and 100 < obstacle[0] < 160  # grey
    assert tuple(_pixel(frame, 9.0, 2.0)) == (255, 255, 255)  # empty floor behind the robot


def test_vec_env_renders_tiles():
    vec = CarmlNavVecEnv(4, render_mode="rgb_array")
    vec.reset()
    assert vec.render().shape == (960, 960, 3)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_record_episode(tmp_path, suffix):
    if suffix == ".mp4":
        pytest.importorskip("imageio_ffmpeg")
    env = gym.make("CarmlNav-v0", render_mode="rgb_array", horizon=8, max_episode_steps=8)
    stats = record_episode(env, tmp_path / f"episode{suffix}", seed=1, fps=5)
    assert stats["path"].stat().st_size > 0 and 1 <= stats["length"] <= 8
    if suffix == ".gif":
        with Image.open(stats["path"]) as gif:
            assert gif.n_frames == stats["length"] + 1


def test_save_video_errors(tmp_path):
    with pytest.raises(ValueError, match="valid: .gif, .mp4"):
        save_video([np.zeros((4, 4, 3), np.uint8)], tmp_path / "x.avi")
    with pytest.raises(ValueError, match="no frames"):
        save_video([], tmp_path / "x.gif")
