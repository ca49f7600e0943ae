"""MAML training curves as window means: the figures of docs/misc/results.md's tables of MAML variants.

Usage: ``python benchmarks/training_windows.py RUN_DIR [RUN_DIR ...] [--window 25]``, each a TensorBoard
run folder of a MAML run (``runs/<exp>/CarmlNav-v0/MAML_<n>``). Per window of meta-iterations it prints
the training batches' success after adaptation and, in brackets, before (``meta/success_after``,
``meta/success_before``); for Meta-SGD runs also the step sizes at the window's end
(``train/fast_lr_min|mean|max``). Reads logs only.
"""

from __future__ import annotations

import argparse

from carml_tools.figures import read_scalars

STEP_SIZES = ("train/fast_lr_min", "train/fast_lr_mean", "train/fast_lr_max")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--window", type=int, default=25)
    args = parser.parse_args()
    if args.window < 1:
        raise ValueError(f"--window must be >= 1, got {args.window}")
    for run in args.runs:
        scalars = read_scalars(run)
        if "meta/success_after" not in scalars:
            raise ValueError(f"{run}: no meta/success_after (not a MAML run on an env that reports success)")
        after, before = scalars["meta/success_after"][1], scalars["meta/success_before"][1]
        print(f"{run}: {len(after)} meta-iterations")
        for start in range(0, len(after), args.window):
            stop = min(start + args.window, len(after))
            window = slice(start, stop)
            line = f"  {start + 1:4d}-{stop:4d}: {after[window].mean():.2f} ({before[window].mean():.2f})"
            if all(tag in scalars for tag in STEP_SIZES):
                low, mean, high = (scalars[tag][1][stop - 1] for tag in STEP_SIZES)
                line += f"  step sizes {low:.4f} / {mean:.4f} / {high:.4f} (min / mean / max)"
            print(line)


if __name__ == "__main__":
    main()
