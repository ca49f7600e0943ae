"""The paper's figures from TensorBoard logs, and pictures of agents: ``python -m carml_tools.figures``.

Learning curves (one PNG per TensorBoard run found under ``--runs``): a MAML run (it logs
``meta/return_before``/``meta/return_after``) gives the average return per meta-iteration before and after
adaptation, the paper's Figures for MAML-1..3; a TD3 run gives every episode's return (``episode/return``,
written by ``sb3_maml.EpisodeReturnLogger``, which the TD3 YAMLs enable) with its running mean over the
last 100 episodes, the paper's Figures for TD3-1..3; a run without it falls back to SB3's
``rollout/ep_rew_mean`` against timesteps.

``--compare`` draws several runs' training success against transitions and wall time; a run is a
TensorBoard folder or the ``curve.csv`` that ``--export-curve`` (called by ``make ship``) writes beside a
shipped agent, so a shipped row can be redrawn after its TensorBoard logs are gone.

For each ``--model`` zip: the robot's paths on a few held-out test layouts (obstacles, start, goal, path;
MAML after one adaptation step) and, unless ``--no-gif``, one episode as a GIF through carml_envs' renderer.
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from carml_tools import evaluate  # noqa: E402
from carml_tools.run_files import read_number_csv  # noqa: E402

Scalars = dict[str, tuple[np.ndarray, np.ndarray]]  # tag -> (steps, values)
MAML_TAGS = ("meta/return_before", "meta/return_after")
GIF_FRAME_SKIP, GIF_PX = 4, 200  # a full 300-step episode in under 1 MB
RUNNING_MEAN_EPISODES = 100  # SB3's ep_info_buffer length, so the curve matches rollout/ep_rew_mean


def save_figure(fig: Any, out_png: Path) -> None:
    """Write a figure (its folder made if needed) and free it."""
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)


def read_scalars(run_dir: str | Path, wall_times: Scalars | None = None) -> Scalars:
    """Every scalar series of one TensorBoard run folder, sorted by step; ``wall_times``, if given, gets
    each tag's (steps, seconds since the run's first event)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    out: Scalars = {}
    for tag in acc.Tags()["scalars"]:
        events = sorted(acc.Scalars(tag), key=lambda e: e.step)
        steps = np.array([e.step for e in events])
        out[tag] = (steps, np.array([e.value for e in events], dtype=np.float64))
        if wall_times is not None:
            wall_times[tag] = (steps, np.array([e.wall_time for e in events], dtype=np.float64))
    if wall_times:
        start = min(w[0] for _, w in wall_times.values() if w.size)
        for tag, (steps, wall) in wall_times.items():
            wall_times[tag] = (steps, wall - start)
    return out


def find_runs(root: str | Path) -> list[Path]:
    """Folders under ``root`` that hold TensorBoard event files, in sorted order."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"no TensorBoard folder at {root}")
    return sorted({p.parent for p in root.rglob("events.out.tfevents.*")})


def run_name(run_dir: Path, root: Path) -> str:
    """A file name for a run: its path under ``root`` without the env id, e.g. ``td3_exp1-TD3_1``."""
    parts = [p for p in run_dir.relative_to(root).parts if p != evaluate.ENV_ID] or [run_dir.name]
    return "-".join(parts)


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every index (fewer at the start), as SB3's ep_rew_mean."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    csum = np.concatenate([[0.0], np.cumsum(values, dtype=np.float64)])
    idx = np.arange(1, len(values) + 1)
    start = np.maximum(idx - window, 0)
    return (csum[idx] - csum[start]) / (idx - start)


def plot_learning_curve(scalars: Scalars, title: str, out_png: Path) -> Path:
    """MAML: return per meta-iteration before/after adaptation; otherwise average return per episode."""
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    if all(t in scalars for t in MAML_TAGS):
        for tag, label in zip(MAML_TAGS, ("before adaptation", "after adaptation"), strict=True):
            values = scalars[tag][1]
            ax.plot(np.arange(1, values.size + 1), values, marker="o", ms=3, label=label)
        ax.set_xlabel("meta-iteration")
        ax.set_ylabel("average return")
        ax.legend()
    elif "episode/return" in scalars:
        episodes, returns = scalars["episode/return"]
        ax.plot(episodes, returns, lw=0.6, alpha=0.45, label="episode return")
        ax.plot(episodes, running_mean(returns, RUNNING_MEAN_EPISODES), lw=1.8, label="mean of last 100")
        ax.set_xlabel("episode")
        ax.set_ylabel("return")
        ax.legend()
    elif "rollout/ep_rew_mean" in scalars:
        steps, values = scalars["rollout/ep_rew_mean"]
        ax.plot(steps, values)
        ax.set_xlabel("timestep")
        ax.set_ylabel("average return (last 100 episodes)")
    else:
        plt.close(fig)
        raise ValueError(f"{title}: no return scalars; need {MAML_TAGS} (MAML) or rollout/ep_rew_mean (SB3)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out_png)
    return out_png


def learning_curves(runs_root: str | Path, out_dir: str | Path) -> list[Path]:
    """One learning-curve PNG per TensorBoard run under ``runs_root``."""
    root, out = Path(runs_root), Path(out_dir)
    written = []
    for run in find_runs(root):
        name = run_name(run, root)
        scalars = read_scalars(run)
        kind = "MAML" if all(t in scalars for t in MAML_TAGS) else "TD3"
        per = "meta-iteration" if kind == "MAML" else "episode"
        written.append(plot_learning_curve(scalars, f"{name}: average return per {per}", out / f"{name}.png"))
    return written


# Success per method, in the order tried: MAML after adaptation, SB3's rolling rate of finished episodes.
SUCCESS_TAGS = ("meta/success_after", "rollout/success_rate")
# What a standard benchmark's PEARL run (no success signal) ships as its curve: its training episodes' mean
# return, asked for by name (--curve-tag), never a silent stand-in for a CarmlNav run's missing success.
RETURN_TAG = "rollout/ep_rew_mean"
CURVE_TAGS = (*SUCCESS_TAGS, RETURN_TAG)


def run_summary(label: str, steps: np.ndarray, success: np.ndarray, seconds: np.ndarray) -> str:
    """One line of figures for a compared run: its budget, wall time, and its success smoothed over a
    twentieth of its points (the raw per-iteration rates are noisy), at its peak and at its end."""
    smooth = running_mean(success, max(1, success.size // 20))
    peak = int(np.argmax(smooth))
    return (
        f"{label}: {steps[-1]:.3g} transitions, {seconds[-1] / 60:.0f} min; success (running mean of "
        f"{max(1, success.size // 20)} points) peak {smooth[peak]:.2f} at {steps[peak]:.3g}, "
        f"end {smooth[-1]:.2f}"
    )


CURVE_FILE = "curve.csv"  # what make ship writes beside a shipped zip: its run's training success
CURVE_COLUMNS = ("transitions", "seconds")


def success_curve(
    run: str | Path, tags: Sequence[str] = SUCCESS_TAGS
) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """(tag, transitions, seconds since the run's first event, training success rate) of a TensorBoard run
    folder, or of a curve CSV ``export_curve`` wrote from one: so a shipped agent's curve can be drawn
    without the TensorBoard logs, which stay on the machine that trained it. ``tags``: the scalars looked
    for, in order (``(RETURN_TAG,)`` for a run without success scalars: PEARL on a standard benchmark)."""
    path = Path(run)
    if path.is_file():
        stored = read_curve(path)
        if stored[0] not in tags:
            raise ValueError(f"{run}: a curve of {stored[0]}, not of {', '.join(tags)}")
        return stored
    wall: Scalars = {}
    scalars = read_scalars(path, wall)
    found = [t for t in tags if t in scalars]
    if not found:
        raise ValueError(f"{run}: no {' or '.join(tags)} scalars")
    tag = found[0]
    steps, values = scalars[tag]
    return tag, steps, wall[tag][1], values


def export_curve(run_dir: str | Path, out_csv: str | Path, tags: Sequence[str] = SUCCESS_TAGS) -> Path:
    """Write a TensorBoard run's ``success_curve`` as CSV: transitions, seconds, then the tag's values."""
    tag, steps, seconds, values = success_curve(run_dir, tags)
    out = Path(out_csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow([*CURVE_COLUMNS, tag])
        for step, second, value in zip(steps.tolist(), seconds.tolist(), values.tolist(), strict=True):
            writer.writerow([int(step), f"{second:.3f}", f"{value:.6g}"])  # TensorBoard stores float32
    return out


def read_curve(path: str | Path) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """The ``success_curve`` stored by ``export_curve``."""

    def header_ok(header: tuple[str, ...]) -> bool:
        return len(header) == 3 and header[:2] == CURVE_COLUMNS and header[2] in CURVE_TAGS

    expected = f"{', '.join(CURVE_COLUMNS)}, one of {CURVE_TAGS}"
    header, data = read_number_csv(Path(path), header_ok, 3, "curve CSV", expected)
    return header[2], data[:, 0], data[:, 1], data[:, 2]


def compare_runs(runs: dict[str, str | Path], out_png: Path) -> Path:
    """One figure, two panels: each run's training success rate against env transitions and against
    wall-clock hours (MAML: its post-adaptation episodes, ``meta/success_after``; SB3 algorithms: the
    rate over the last 100 episodes, ``rollout/success_rate``), and print each run's ``run_summary``.
    A run is a TensorBoard folder or a shipped agent's curve CSV (``success_curve``)."""
    # Read every run first, so that a bad one raises before a figure is opened.
    curves = {label: success_curve(run) for label, run in runs.items()}
    fig, (by_steps, by_time) = plt.subplots(1, 2, figsize=(11, 3.8), dpi=100, sharey=True)
    for label, (_, steps, seconds, values) in curves.items():
        by_steps.plot(steps, values, lw=1.2, label=label)
        by_time.plot(seconds / 3600, values, lw=1.2, label=label)
        print(run_summary(label, steps, values, seconds))
    by_steps.set_xscale("log")  # off-policy TD3 uses ~100x fewer transitions than the on-policy methods
    by_steps.set_xlabel("env transitions (as each algorithm counts them; log scale)")
    by_time.set_xlabel("wall-clock hours")
    by_steps.set_ylabel("training success rate")
    for ax in (by_steps, by_time):
        ax.grid(alpha=0.3)
    by_time.legend(loc="lower right")
    fig.tight_layout()
    save_figure(fig, out_png)
    return out_png


def draw_episode(
    ax: Any,
    task: Any,
    episode: evaluate.Episode,
    arena_size: float,
    goal_radius: float,
    normalized: bool = False,
) -> None:
    """Obstacles grey, start green with its heading, goal red (its radius), path blue; title says the end.
    ``normalized``: the path was observed with ``normalize_obs=True`` (x -> 2 x / arena_size - 1)."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    assert episode.path is not None  # CarmlNav evaluations track the path
    path = (episode.path + 1.0) * arena_size / 2 if normalized else episode.path

    ax.add_patch(Rectangle((0, 0), arena_size, arena_size, fill=False, lw=1.5, color="k"))
    for obstacle in task.obstacles:
        ax.add_patch(Polygon(np.asarray(obstacle.exterior.coords), closed=True, color="0.55"))
    sx, sy, sth = task.start
    ax.add_patch(Circle(task.goal[:2], goal_radius, color="tab:red", alpha=0.6))
    ax.plot(path[:, 0], path[:, 1], color="tab:blue", lw=1.5)
    ax.plot(sx, sy, "o", color="tab:green")
    ax.arrow(sx, sy, 0.8 * np.cos(sth), 0.8 * np.sin(sth), color="tab:green", width=0.05)
    ax.set_xlim(0, arena_size)
    ax.set_ylim(0, arena_size)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"{episode.outcome}, {episode.length} steps, return {episode.ret:.0f}", fontsize=8)


def model_env_kwargs(model_path: str | Path, overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The env kwargs the model trained with (rl_zoo3's saved config), updated by ``overrides``."""
    return {**evaluate.saved_env_kwargs(model_path), **(overrides or {})}


def model_episodes(
    model_path: str | Path, n_layouts: int, seed: int, env_kwargs: dict[str, Any] | None = None
) -> tuple[list[Any], list[evaluate.Episode]]:
    """Held-out tasks and one deterministic episode of the model on each (MAML: after one step)."""
    algo = evaluate.detect_algo(model_path)
    env_kwargs = model_env_kwargs(model_path, env_kwargs)
    tasks = evaluate.held_out_tasks(n_layouts, env_kwargs, seed)
    model = evaluate.load_model(model_path, algo)
    predictor = evaluate.task_predictor(model, algo, tasks, env_kwargs, seed)
    return tasks, evaluate.episodes_on_tasks(predictor, tasks, env_kwargs, seed)


def draw_layouts(
    model_path: str | Path,
    out_png: Path,
    tasks: Sequence[Any],
    episodes: Sequence[evaluate.Episode],
    title: str,
    env_kwargs: dict[str, Any] | None = None,
    searched: Sequence[Sequence[np.ndarray]] | None = None,
) -> Path:
    """One panel per task: its episode (``draw_episode``) and, if given, the paths it was adapted from
    (thin grey), in the model's env settings."""
    import carml_envs

    config = carml_envs.NavConfig.from_kwargs(**model_env_kwargs(model_path, env_kwargs))
    cols = min(len(tasks), 4)
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.8 * rows), dpi=100, squeeze=False)
    for m, (ax, task, episode) in enumerate(zip(axes.flat, tasks, episodes, strict=False)):
        draw_episode(ax, task, episode, config.arena_size, config.goal_radius, config.normalize_obs)
        for path in searched[m] if searched is not None else []:
            ax.plot(path[:, 0], path[:, 1], color="0.35", lw=0.5, alpha=0.5, zorder=1)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, out_png)
    return out_png


def plot_trajectories(
    model_path: str | Path,
    out_png: Path,
    n_layouts: int = 4,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
) -> Path:
    """Paths of a trained model on ``n_layouts`` held-out test layouts, one panel each."""
    tasks, episodes = model_episodes(model_path, n_layouts, seed, env_kwargs)
    title = f"{model_stem(model_path)}: held-out test layouts"
    return draw_layouts(model_path, out_png, tasks, episodes, title, env_kwargs)


def adaptation_episodes(
    model_path: str | Path, n_layouts: int, seed: int = 0, env_kwargs: dict[str, Any] | None = None
) -> tuple[list[Any], list[list[np.ndarray]], list[evaluate.Episode]]:
    """Held-out tasks, for each the paths (world metres, [steps + 1, 2]) of the MAML meta-policy's
    ``fast_batch_size`` sampled episodes that one inner step learns from, and the deterministic episode of
    the policy adapted by that step."""
    import torch as th

    import carml_envs
    from sb3_maml import MAML
    from sb3_maml.common.adaptation import adaptation_path

    if evaluate.detect_algo(model_path) != "maml":
        raise ValueError(f"{model_path}: the adaptation picture needs a MAML zip")
    env_kwargs = model_env_kwargs(model_path, env_kwargs)
    config = carml_envs.NavConfig.from_kwargs(**env_kwargs)
    tasks = evaluate.held_out_tasks(n_layouts, env_kwargs, seed)
    model = cast(MAML, evaluate.load_model(model_path, "maml"))
    n_episodes = model.fast_batch_size
    venv = evaluate.make_eval_env(len(tasks) * n_episodes, env_kwargs, seed)
    th.manual_seed(seed)
    (_, _, searched), (_, adapted, _) = adaptation_path(model, venv, tasks, 1, n_episodes, sample_last=False)
    venv.close()
    predictor = evaluate.per_task_predictor(model.policy, adapted)
    after = evaluate.episodes_on_tasks(predictor, tasks, env_kwargs, seed)
    assert searched is not None  # sampled before the step
    xy = searched.obs[..., 129:131].astype(np.float64)  # [M, T, B, 2]: the robot's observed position
    if config.normalize_obs:
        xy = (xy + 1.0) * config.arena_size / 2
    paths = [[xy[m, searched.mask[m, :, b] > 0, b] for b in range(n_episodes)] for m in range(len(tasks))]
    return tasks, paths, after


def plot_adaptation(
    model_path: str | Path,
    out_png: Path,
    n_layouts: int = 4,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
) -> Path:
    """Where a MAML model searched and where it went, on ``n_layouts`` held-out tasks: the meta-policy's
    sampled episodes that the inner step learns from (thin grey), then the deterministic episode of the
    policy adapted by one step on them (blue, as ``plot_trajectories``)."""
    tasks, searched, after = adaptation_episodes(model_path, n_layouts, seed, env_kwargs)
    n_episodes = len(searched[0]) if searched else 0
    title = f"{model_stem(model_path)}: {n_episodes} episodes before adaptation (grey), after one step (blue)"
    return draw_layouts(model_path, out_png, tasks, after, title, env_kwargs, searched)


def save_episode_gif(
    model_path: str | Path,
    out_gif: Path,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    frame_skip: int = GIF_FRAME_SKIP,
    size_px: int = GIF_PX,
) -> Path:
    """One held-out episode of the model rendered by the env (``render_mode="rgb_array"``), every
    ``frame_skip``-th frame shrunk to ``size_px`` (a full 300-step episode at 480 px is ~13 MB), saved with
    carml_envs' ``save_video``."""
    import gymnasium as gym
    from PIL import Image

    from carml_envs.rendering import save_video

    if frame_skip < 1 or size_px < 16:
        raise ValueError(f"need frame_skip >= 1 and size_px >= 16, got {frame_skip}, {size_px}")
    algo = evaluate.detect_algo(model_path)
    env_kwargs = model_env_kwargs(model_path, env_kwargs)
    (task,) = evaluate.held_out_tasks(1, env_kwargs, seed)
    model = evaluate.load_model(model_path, algo)
    predict = evaluate.task_predictor(model, algo, [task], env_kwargs, seed)
    env = gym.make(evaluate.ENV_ID, render_mode="rgb_array", **env_kwargs)
    obs, _ = env.reset(seed=seed, options={"task": task})
    frames, done, t = [env.render()], False, 0
    while not done:
        obs, _, terminated, truncated, _ = env.step(predict(obs[None])[0])
        done, t = terminated or truncated, t + 1
        if done or t % frame_skip == 0:
            frames.append(env.render())
    env.close()
    # rgb_array frames are images; Image.LANCZOS is Image.Resampling.LANCZOS, which PIL's stubs name.
    small = [
        np.asarray(Image.fromarray(cast(np.ndarray, f)).resize((size_px, size_px), Image.Resampling.LANCZOS))
        for f in frames
    ]
    out_gif.parent.mkdir(parents=True, exist_ok=True)
    fps = max(1, round(env.metadata.get("render_fps", 10) / frame_skip))
    return save_video(small, out_gif, fps=fps)


def model_stem(model_path: str | Path) -> str:
    """File stem for a model's pictures: rl_zoo3's ``logs/<exp>/<algo>/<env>_<n>/<env>.zip`` gives
    ``<exp>-<env>_<n>``, a shipped ``trained_agents/<algo>/<env>_<n>/<env>.zip`` ``<algo>-<env>_<n>``;
    any other zip its own stem."""
    path = Path(model_path)
    if path.parent.name.startswith(f"{path.stem}_") and len(path.parents) >= 3:  # any env id
        group = path.parents[1] if path.parents[2].name == "trained_agents" else path.parents[2]
        return f"{group.name}-{path.parent.name}"
    return path.stem


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m carml_tools.figures", description=__doc__.split("\n")[0])
    parser.add_argument("--runs", default="runs", help="TensorBoard root (rl_zoo3's -tb folder)")
    parser.add_argument("--out", default="docs/figures", help="where the PNGs (and GIFs) go")
    parser.add_argument(
        "--model", nargs="+", action="extend", default=[], help="model zips to draw on held-out layouts"
    )
    parser.add_argument("--n-layouts", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-gif", action="store_true", help="skip the episode GIF")
    parser.add_argument(
        "--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE", help="override saved ones"
    )
    parser.add_argument(
        "--compare",
        nargs="+",
        default=[],
        metavar="LABEL=RUN",
        help="runs drawn together in OUT/NAME.png (success vs transitions and time): TensorBoard run "
        f"folders or shipped agents' {CURVE_FILE}",
    )
    parser.add_argument(
        "--export-curve",
        nargs=2,
        metavar=("RUN_DIR", "CSV"),
        help="write a TensorBoard run's training success curve to CSV (make ship does, beside the zip)",
    )
    parser.add_argument(
        "--curve-tag",
        choices=CURVE_TAGS,
        default=None,
        help=f"--export-curve: the scalar exported (default the success tags; {RETURN_TAG} for a run "
        "without success, as PEARL's on a standard benchmark)",
    )
    parser.add_argument("--compare-name", default="comparison", help="NAME of the --compare figure")
    return parser


def main(argv: Sequence[str] | None = None) -> list[Path]:
    """Write every figure and print where."""
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    env_kwargs = evaluate.parse_kwargs(args.env_kwargs)
    pairs = [item.partition("=") for item in args.compare]
    compare = {label: run for label, eq, run in pairs if eq and label and run}
    if len(compare) != len(args.compare):
        raise ValueError(f"--compare takes LABEL=RUN items with distinct labels, got {args.compare}")
    written = []
    if args.export_curve:
        tags = SUCCESS_TAGS if args.curve_tag is None else (args.curve_tag,)
        run_dir, out_csv = args.export_curve
        written.append(export_curve(run_dir, out_csv, tags=tags))
    if compare:
        written.append(compare_runs(compare, out / f"{args.compare_name}.png"))
    if (Path(args.runs).is_dir() or not args.model) and not compare and not args.export_curve:
        written += learning_curves(args.runs, out)
    for model_path in args.model:
        stem = model_stem(model_path)
        png = out / f"{stem}-trajectories.png"
        written.append(plot_trajectories(model_path, png, args.n_layouts, args.seed, env_kwargs))
        if evaluate.detect_algo(model_path) == "maml":  # where it searched, where it went
            png = out / f"{stem}-adaptation.png"
            written.append(plot_adaptation(model_path, png, args.n_layouts, args.seed, env_kwargs))
        if not args.no_gif:
            written.append(save_episode_gif(model_path, out / f"{stem}-episode.gif", args.seed, env_kwargs))
    for path in written:
        print(f"wrote {path}")
    return written


if __name__ == "__main__":
    main()
