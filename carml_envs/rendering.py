"""Drawing CarmlNav worlds with matplotlib, and saving episodes as GIF (Pillow) or MP4 (imageio).

Colours follow the paper's figure: obstacles grey, the robot green (a line shows its heading), the
goal red; LIDAR rays are drawn from the robot to their hit points.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from carml_envs.batch import NavBatch
from carml_envs.config import NavConfig


class NavRenderer:
    """One matplotlib figure reused for every frame: ``draw(batch, i)`` renders world ``i``."""

    def __init__(self, config: NavConfig, human: bool = False, size_px: int = 480) -> None:
        self.config = config
        self.human = human
        dpi = 100
        if human:
            import matplotlib.pyplot as plt

            plt.ion()
            self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1))

    def draw(self, batch: NavBatch, i: int) -> np.ndarray | None:
        """Draw world ``i`` of ``batch``; an ``uint8 [H, W, 3]`` image, or None in human mode."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Circle
        from matplotlib.patches import Polygon as PolygonPatch

        cfg, ax = self.config, self.ax
        ax.clear()
        ax.set_xlim(0, cfg.arena_size)
        ax.set_ylim(0, cfg.arena_size)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.add_patch(
            PolygonPatch(
                [[0.0, 0.0], [cfg.arena_size, 0.0], [cfg.arena_size, cfg.arena_size], [0.0, cfg.arena_size]],
                closed=True,
                fill=False,
                edgecolor="dimgrey",
                linewidth=4,
            )
        )
        task = batch.tasks[i]
        for poly in task.obstacles if task is not None else ():
            ax.add_patch(PolygonPatch(np.asarray(poly.exterior.coords), closed=True, facecolor="grey"))
        x, y, theta = batch.pose[i]
        angles = theta + batch.offsets
        ranges = batch.ranges[i]
        hits = np.stack([x + ranges * np.cos(angles), y + ranges * np.sin(angles)], axis=1)
        rays = np.stack([np.broadcast_to([x, y], hits.shape), hits], axis=1)
        # matplotlib's stubs want a sequence of segments; it takes an [M, 2, 2] array as well.
        ax.add_collection(LineCollection(rays, colors="orange", linewidths=0.4, alpha=0.6))  # type: ignore[arg-type]
        gx, gy, _ = batch.goal[i]
        ax.add_patch(Circle((gx, gy), cfg.goal_radius, color="red", zorder=3))
        ax.add_patch(Circle((x, y), cfg.robot_radius, color="green", zorder=3))
        tip = (x + 1.5 * cfg.robot_radius * np.cos(theta), y + 1.5 * cfg.robot_radius * np.sin(theta))
        ax.plot([x, tip[0]], [y, tip[1]], color="darkgreen", linewidth=2, zorder=4)
        if self.human:
            import matplotlib.pyplot as plt

            self.fig.canvas.draw_idle()
            plt.pause(0.001)
            return None
        canvas = self.fig.canvas
        assert isinstance(canvas, FigureCanvasAgg)  # attached in __init__ when not in human mode
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


def save_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write ``uint8 [H, W, 3]`` frames to ``path``: ``.gif`` (Pillow) or ``.mp4`` (imageio + ffmpeg)."""
    path = Path(path)
    if len(frames) == 0:
        raise ValueError("no frames to save")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
        images[0].save(
            path, save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)), loop=0
        )
    elif suffix == ".mp4":
        try:
            import imageio.v2 as imageio
        except ImportError as err:
            raise ImportError(
                "saving .mp4 needs imageio and imageio-ffmpeg: pip install 'imageio[ffmpeg]'"
            ) from err
        imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames], fps=fps, macro_block_size=1)
    else:
        raise ValueError(f"unsupported video format {path.suffix!r}; valid: .gif, .mp4")
    return path


def record_episode(
    env: Any,
    path: str | Path,
    policy: Callable[[np.ndarray], np.ndarray] | None = None,
    seed: int | None = None,
    fps: int = 10,
) -> dict[str, Any]:
    """Run one episode of an ``rgb_array`` env with ``policy(obs) -> action`` (default: random actions),
    save it with `save_video`, and return its ``return``, ``length``, ``is_success`` and ``path``."""
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record_episode needs an env made with render_mode='rgb_array'")
    obs, _ = env.reset(seed=seed)
    if seed is not None:
        env.action_space.seed(seed)
    frames, total, info = [env.render()], 0.0, {}
    done = False
    while not done:
        action = env.action_space.sample() if policy is None else policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        frames.append(env.render())
        done = terminated or truncated
    saved = save_video(frames, path, fps=fps)
    return {
        "return": total,
        "length": len(frames) - 1,
        "is_success": bool(info.get("is_success")),
        "path": saved,
    }
