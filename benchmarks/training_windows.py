"""MAML training curves as window means: the figures of docs/misc/results.md's tables of MAML variants,
of docs/misc/hidden_tasks.md's training windows and of the benchmarks' return windows.

Usage: ``python benchmarks/training_windows.py RUN [RUN ...] [--window 25]``, each a TensorBoard run folder
of a MAML run (``runs/<exp>/CarmlNav-v0/MAML_<n>``), or a standard benchmark's curve
(``carml_tools.benchmark_curves``: a shipped ``curve.csv``, a part CSV or a sitting's event file). Per
window of meta-iterations it prints the training batches' success after adaptation and, in brackets,
before (``meta/success_after``, ``meta/success_before``), then their collision rates where the env reports
them; a benchmark curve, which has no success, gets its mean returns before and after instead. For
Meta-SGD runs also the step sizes at the window's end (``train/fast_lr_min|mean|max``). Reads logs only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from carml_tools import benchmark_curves
from carml_tools.figures import read_scalars

STEP_SIZES = ("train/fast_lr_min", "train/fast_lr_mean", "train/fast_lr_max")
# name -> (tag after, tag before), printed in this order where the run logs them
SERIES = {"success": "meta/success", "collision": "meta/collision"}


def window_series(run: str) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict]:
    """(name -> (after, before) per meta-iteration, every scalar of a TensorBoard run ({} for a curve))."""
    path = Path(run)
    if path.is_file():
        curve = benchmark_curves.read_part(path)
        return {"return": (curve[:, 3], curve[:, 2])}, {}
    scalars = read_scalars(run)
    if "meta/success_after" not in scalars:
        raise ValueError(f"{run}: no meta/success_after (not a MAML run on an env that reports success)")
    series = {
        name: (scalars[f"{tag}_after"][1], scalars[f"{tag}_before"][1])
        for name, tag in SERIES.items()
        if f"{tag}_after" in scalars and f"{tag}_before" in scalars
    }
    return series, scalars


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--window", type=int, default=25)
    args = parser.parse_args()
    if args.window < 1:
        raise ValueError(f"--window must be >= 1, got {args.window}")
    for run in args.runs:
        series, scalars = window_series(run)
        n = len(next(iter(series.values()))[0])
        print(f"{run}: {n} meta-iterations; per window: after adaptation (before)")
        for start in range(0, n, args.window):
            stop = min(start + args.window, n)
            window = slice(start, stop)
            line = f"  {start + 1:4d}-{stop:4d}:"
            for name, (after, before) in series.items():
                digits = 1 if name == "return" else 2
                line += f"  {name} {after[window].mean():.{digits}f} ({before[window].mean():.{digits}f})"
            if all(tag in scalars for tag in STEP_SIZES):
                low, mean, high = (scalars[tag][1][stop - 1] for tag in STEP_SIZES)
                line += f"  step sizes {low:.4f} / {mean:.4f} / {high:.4f} (min / mean / max)"
            print(line)


if __name__ == "__main__":
    main()
