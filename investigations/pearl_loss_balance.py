"""How much does the KL weigh in PEARL's encoder loss? The training losses of PEARL runs, side by side.

Usage: ``python investigations/pearl_loss_balance.py LABEL=RUN_DIR ... [--iterations FIRST LAST]``.
PEARL's encoder is trained by the critics' squared error plus ``kl_lambda`` times the KL of its posterior
to the prior (and, with ``reward_decoder_coef``, the decoder's error). The critics' error grows with the
square of ``reward_scale``, so a smaller scale weighs the KL more. For each TensorBoard run folder this
prints, over the same training iterations of every run (default: the iterations all of them reached), the
range (min-max) and the median of ``train/critic_loss``, ``train/kl_divergence`` and, where logged,
``train/reward_decoder_loss``: the figures the page "PEARL on the hidden goal" (docs/misc/hidden_tasks.md)
quotes. The logs stay on the machine that trained them; the printed table is committed beside the page.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from carml_tools.figures import read_scalars

TAGS = ("train/critic_loss", "train/kl_divergence", "train/reward_decoder_loss")


def loss_table(runs: dict[str, Path], iterations: tuple[int, int] | None = None) -> str:
    """The table: one row per run and tag over iterations FIRST..LAST (1-based, inclusive)."""
    scalars = {label: read_scalars(run) for label, run in runs.items()}
    for label, found in scalars.items():
        if TAGS[0] not in found:
            raise ValueError(f"{runs[label]}: no {TAGS[0]} scalars (not a PEARL run folder?)")
    reached = min(len(found[TAGS[0]][1]) for found in scalars.values())
    first, last = (1, reached) if iterations is None else iterations
    if not 1 <= first <= last <= reached:
        raise ValueError(f"--iterations must lie in 1..{reached} (the iterations every run reached)")
    lines = [f"iterations {first}-{last} of each run (train/* scalars, one per iteration)"]
    lines.append(f"{'run':<24} {'scalar':<28} {'min':>9} {'max':>9} {'median':>9}")
    for label, found in scalars.items():
        for tag in TAGS:
            if tag not in found:
                continue
            values = found[tag][1][first - 1 : last]
            lines.append(
                f"{label:<24} {tag:<28} {values.min():>9.3g} {values.max():>9.3g} {np.median(values):>9.3g}"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR", help="TensorBoard run folders")
    parser.add_argument("--iterations", nargs=2, type=int, metavar=("FIRST", "LAST"))
    args = parser.parse_args()
    pairs = [item.partition("=") for item in args.runs]
    runs = {label: Path(run) for label, eq, run in pairs if eq and label and run}
    if len(runs) != len(args.runs):
        raise ValueError(f"runs are LABEL=RUN_DIR items with distinct labels, got {args.runs}")
    print(loss_table(runs, None if args.iterations is None else tuple(args.iterations)))


if __name__ == "__main__":
    main()
