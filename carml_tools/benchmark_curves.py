"""A standard meta-RL benchmark's training curve beside the published numbers:
``python -m carml_tools.benchmark_curves {export,plot}``.

A full-budget run (``maml_halfcheetah_vel``: 500 meta-iterations, about 3 hours on 2 ranks) is split across
sittings, and each sitting's TensorBoard run stays on the machine that wrote it. ``export`` writes a
part's curve (or several parts joined) as CSV, one row per meta-iteration: transitions, seconds since the
part started, and the training batch's mean return before and after adaptation (``meta/return_before``/
``meta/return_after``).
``export --until N`` keeps the rows up to the checkpoint of N transitions that the next sitting continues
from. ``plot`` joins the parts (CSVs, TensorBoard folders or a sitting's event file) in transition order,
each part's clock continuing where the previous part's stopped (the hours spent training, not the time
between sittings), and draws both returns against meta-iterations and wall-clock hours with the published
figures marked (``PUBLISHED``). A run resumed on the same machine goes on in the same TensorBoard folder, in
an event file of its own: each sitting's event file is then its part.

A part's clock: TensorBoard stamps each iteration's scalars when the iteration ends, so a part's seconds
are its stamps since the first one plus the first iteration's own time (``time/sample_s``, ``time/inner_s``
and ``time/outer_s``, which the algorithm logs).
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from carml_tools.run_files import read_number_csv

COLUMNS = ("transitions", "seconds", "return_before", "return_after")
RETURN_TAGS = ("meta/return_before", "meta/return_after")
FIRST_ITERATION_TAGS = ("time/sample_s", "time/inner_s", "time/outer_s")
EVENTS = "events.out.tfevents."
# env id -> (label, low, high, which return it marks): the published numbers a run is set beside.
PUBLISHED: dict[str, list[tuple[str, float, float, str]]] = {
    "HalfCheetahVel-v0": [
        ("MAML paper Fig. 5, 0 steps (read from the figure)", -140.0, -130.0, "before"),
        ("MAML paper Fig. 5, 1 step (read from the figure)", -80.0, -70.0, "after"),
        ("ANIL Table 2: MAML after adaptation, ± 1 sd", -139.0 - 18.9, -139.0 + 18.9, "after"),
    ],
    "HalfCheetahDir-v0": [  # the figure's forward/backward panel, whose axis runs 0 to 400: read to ±25
        ("MAML paper Fig. 5, 0 steps (read from the figure)", -25.0, 25.0, "before"),
        ("MAML paper Fig. 5, 1 step (read from the figure)", 275.0, 325.0, "after"),
        ("ANIL Table 2: MAML after adaptation, ± 1 sd", 170.4 - 21.0, 170.4 + 21.0, "after"),
    ],
}


def read_part(path: str | Path) -> np.ndarray:
    """One part's curve [iterations, 4] (``COLUMNS``): a CSV ``export`` wrote, a TensorBoard run folder,
    or one TensorBoard event file. Each sitting writes an event file of its own, and a run resumed on the
    same machine goes on in the same folder: a folder with several is refused (its clock would count the
    hours between sittings), and each sitting's event file is then a part of its own."""
    path = Path(path)
    if path.is_dir():
        sittings = sorted(path.glob(f"{EVENTS}*"))
        if len(sittings) > 1:
            raise ValueError(
                f"{path} holds {len(sittings)} sittings' event files "
                f"({', '.join(p.name for p in sittings)}): pass the sitting's event file as the part"
            )
        curve = _read_tensorboard(path)
    elif path.name.startswith(EVENTS):
        curve = _read_tensorboard(path)
    elif path.is_file():
        curve = _read_csv(path)
    else:
        raise ValueError(f"{path}: neither a curve CSV nor a TensorBoard run folder or event file")
    if (np.diff(curve[:, 0]) <= 0).any():
        raise ValueError(f"{path}: the transition counts do not increase, so it is not one sitting's part")
    return curve


def _read_tensorboard(path: Path) -> np.ndarray:
    from carml_tools.figures import read_scalars

    wall: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    scalars = read_scalars(path, wall)
    missing = [t for t in (*RETURN_TAGS, *FIRST_ITERATION_TAGS) if t not in scalars]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)} scalars; is it a MAML or ProMP run?")
    steps, before = scalars[RETURN_TAGS[0]]
    after_steps, after = scalars[RETURN_TAGS[1]]
    if not np.array_equal(steps, after_steps):
        raise ValueError(f"{path}: the before- and after-adaptation returns are logged at different steps")
    first = sum(float(scalars[t][1][0]) for t in FIRST_ITERATION_TAGS)
    seconds = wall[RETURN_TAGS[1]][1]
    return np.column_stack([steps, seconds - seconds[0] + first, before, after]).astype(np.float64)


def _read_csv(path: Path) -> np.ndarray:
    return read_number_csv(path, COLUMNS.__eq__, len(COLUMNS), "benchmark curve CSV", ", ".join(COLUMNS))[1]


def export(parts: Sequence[str | Path], out_csv: str | Path, until: int | None = None) -> Path:
    """Write the parts' curve (``join_parts``; one part: ``read_part``'s) as CSV; ``until``: only its rows
    up to that many transitions, the checkpoint the next sitting continues from (the iterations after it
    are trained again there). ``make ship`` writes a run's whole curve so, from the parts carried in
    ``checkpoints/<EXP>/`` and the last sitting's TensorBoard run."""
    curve = join_parts(parts)
    if until is not None:
        curve = curve[curve[:, 0] <= until]
        if not len(curve):
            raise ValueError(
                f"{', '.join(map(str, parts))}: no meta-iteration ends at or before {until} transitions"
            )
    out = Path(out_csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS)
        for steps, seconds, before, after in curve.tolist():
            writer.writerow([int(steps), f"{seconds:.3f}", f"{before:.6g}", f"{after:.6g}"])  # float32 in TB
    return out


def join_parts(parts: Sequence[str | Path]) -> np.ndarray:
    """The parts' curves as one run: in order of their first transition count, each part's seconds offset
    by the end of the previous part's. A part that does not begin after the previous one ends (an overlap,
    or the same part twice) is refused: the parts of one run continue each other."""
    if not parts:
        raise ValueError("no parts to join")
    curves = sorted((read_part(p) for p in parts), key=lambda c: c[0, 0])
    joined = [curves[0]]
    for curve in curves[1:]:
        if curve[0, 0] <= joined[-1][-1, 0]:
            raise ValueError(
                f"a part starting at {int(curve[0, 0])} transitions overlaps one that ends at "
                f"{int(joined[-1][-1, 0])}: the parts must continue each other"
            )
        joined.append(curve + np.array([0.0, joined[-1][-1, 1], 0.0, 0.0]))
    return np.concatenate(joined)


def plot(curve: np.ndarray, env_id: str, out_png: str | Path, title: str | None = None) -> Path:
    """Two panels: the training batch's mean return before and after adaptation against meta-iterations
    and wall-clock hours, with ``PUBLISHED``'s numbers for ``env_id`` as bands; prints the last row."""
    import matplotlib.pyplot as plt

    from carml_tools.figures import save_figure  # also selects matplotlib's Agg backend

    iterations = np.arange(1, len(curve) + 1)
    hours = curve[:, 1] / 3600
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), dpi=100, sharey=True)
    colors = {"before": "tab:blue", "after": "tab:orange"}
    for ax, x, xlabel in ((axes[0], iterations, "meta-iterations"), (axes[1], hours, "wall-clock hours")):
        ax.plot(x, curve[:, 2], color=colors["before"], lw=1.0, label="before adaptation")
        ax.plot(x, curve[:, 3], color=colors["after"], lw=1.0, label="after one inner step")
        for i, (label, low, high, which) in enumerate(PUBLISHED.get(env_id, [])):
            hatch = None if i % 2 == 0 else "//"
            ax.axhspan(low, high, color=colors[which], alpha=0.15, hatch=hatch, label=label)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("training batch's mean return")
    fig.suptitle(title or f"{env_id}: {len(curve)} meta-iterations, {curve[-1, 0]:.3g} transitions")
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    out = Path(out_png)
    save_figure(fig, out)
    print(
        f"{env_id}: {len(curve)} meta-iterations, {curve[-1, 0]:.3g} transitions, {hours[-1]:.2f} h; "
        f"last return before {curve[-1, 2]:.1f}, after {curve[-1, 3]:.1f}"
    )
    return out


def return_curve(path: str | Path) -> tuple[str, np.ndarray]:
    """(what it is, [rows, 3]: transitions, seconds, return) of a shipped curve CSV: a meta-algorithm's
    (``COLUMNS``: its return after adaptation) or PEARL's (``carml_tools.figures.export_curve`` of
    ``rollout/ep_rew_mean``: its training episodes' return, z from the prior or the posterior)."""
    from carml_tools.figures import RETURN_TAG, read_curve

    with Path(path).open() as f:
        header = f.readline().strip().split(",")
    if header == list(COLUMNS):
        curve = read_part(path)
        return "return after one inner step", curve[:, [0, 1, 3]]
    tag, steps, seconds, values = read_curve(path)
    if tag != RETURN_TAG:
        raise ValueError(f"{path}: a curve of {tag}, not a return")
    return "training episodes' return", np.stack([steps, seconds, values], axis=1)


def compare(curves: dict[str, str | Path], env_id: str, out_png: str | Path) -> Path:
    """Two panels: each run's training return (``return_curve``) against env transitions (log scale: the
    algorithms' budgets differ by orders of magnitude) and wall-clock hours, ``PUBLISHED``'s after-adaptation
    numbers as bands; prints each run's budget and its last return."""
    import matplotlib.pyplot as plt

    from carml_tools.figures import save_figure

    read = {label: return_curve(path) for label, path in curves.items()}  # a bad file fails before drawing
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), dpi=100, sharey=True)
    for label, (kind, curve) in read.items():
        for ax, x in ((axes[0], curve[:, 0]), (axes[1], curve[:, 1] / 3600)):
            ax.plot(x, curve[:, 2], lw=1.0, label=f"{label} ({kind})")
        budget = f"{curve[-1, 0]:.3g} transitions, {curve[-1, 1] / 3600:.2f} h"
        print(f"{label}: {budget}; last {kind} {curve[-1, 2]:.1f}")
    for i, (label, low, high, which) in enumerate(PUBLISHED.get(env_id, [])):
        if which == "after":
            for ax in axes:
                ax.axhspan(low, high, color="grey", alpha=0.12, hatch=None if i % 2 else "//", label=label)
    axes[0].set_xscale("log")
    axes[0].set_xlabel("env transitions (log scale)")
    axes[1].set_xlabel("wall-clock hours")
    axes[0].set_ylabel("training return")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(env_id)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.legend(*axes[1].get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8, frameon=False)
    out = Path(out_png)
    save_figure(fig, out)
    return out


def main(argv: Sequence[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="parts (CSVs, TensorBoard folders or event files) joined, as one CSV")
    ex.add_argument("parts", nargs="+")
    ex.add_argument("out_csv")
    ex.add_argument("--until", type=int, default=None, help="keep the rows up to this many transitions")
    pl = sub.add_parser("plot", help="join parts (CSVs, TensorBoard folders or event files) and draw them")
    pl.add_argument("parts", nargs="+")
    pl.add_argument("--env", required=True, help=f"the env id; published numbers for {sorted(PUBLISHED)}")
    pl.add_argument("--out", required=True, help="PNG path")
    pl.add_argument("--title", default=None)
    cp = sub.add_parser("compare", help="several runs' training returns against transitions and hours")
    cp.add_argument("curves", nargs="+", metavar="LABEL=CSV", help="shipped curve CSVs, each with a label")
    cp.add_argument("--env", required=True, help=f"the env id; published numbers for {sorted(PUBLISHED)}")
    cp.add_argument("--out", required=True, help="PNG path")
    args = parser.parse_args(argv)
    if args.command == "export":
        return export(args.parts, args.out_csv, args.until)
    if args.command == "compare":
        pairs = [item.partition("=") for item in args.curves]
        curves = {label: path for label, eq, path in pairs if eq and label and path}
        if len(curves) != len(args.curves):
            raise ValueError(f"compare takes LABEL=CSV items with distinct labels, got {args.curves}")
        return compare(curves, args.env, args.out)
    return plot(join_parts(args.parts), args.env, args.out, args.title)


if __name__ == "__main__":
    main()
