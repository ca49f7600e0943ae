"""Learning benchmark: meta-training curves of MAML-TRPO under different settings, same seeds.

For each ``--cg-subsample`` value and seed it trains a fresh ``MAML`` (second-order, LVC, the issue's
defaults otherwise) for ``--iterations`` meta-iterations and prints, per run, the post-adaptation return
of every meta-iteration (``meta/return_after``, on that iteration's fresh tasks) and a summary line:
the mean of the first and of the last ``--window`` iterations, the mean pre-adaptation return of the
last window, and seconds per meta-iteration. Both runs of a seed see the same tasks at the first
iteration; after that their parameters differ, so their episodes do too.

Cases: ``point`` (the MAML paper's 2-D point navigation, ``tests/point_env.py``, 20 x 20 x 100) and
``carml`` (CarmlNav-v0 with ``normalize_obs`` and ``relative_goal``, 20 x 20 x up to 300).

Usage: ``python benchmarks/learning_maml.py --case point --iterations 20 --seeds 0 1 2
--cg-subsample 1.0 0.2 [--curvature-dtype bfloat16]`` (one torch thread).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from meta_iteration import Capture  # benchmarks/ is this script's directory, so on sys.path
from stable_baselines3.common.logger import Logger

ROOT = Path(__file__).resolve().parents[1]


def make_env(case: str):
    if case == "point":
        sys.path.insert(0, str(ROOT / "tests"))
        from point_env import PointNavVecEnv

        return PointNavVecEnv(400)
    import carml_envs

    return carml_envs.CarmlNavVecEnv(400, normalize_obs=True, relative_goal=True)


def run(
    case: str, cg_subsample: float, seed: int, iterations: int, window: int, curvature_dtype: str | None
) -> None:
    from sb3_maml import MAML
    from sb3_maml.zoo import StopAfterMetaIterations

    model = MAML(
        "MlpPolicy", make_env(case), seed=seed, cg_subsample=cg_subsample, curvature_dtype=curvature_dtype
    )
    capture = Capture()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    start = time.perf_counter()
    model.learn(10**12, callback=StopAfterMetaIterations(iterations))
    seconds = (time.perf_counter() - start) / max(len(capture.rows), 1)
    after = np.array([r["meta/return_after"] for r in capture.rows])
    before = np.array([r["meta/return_before"] for r in capture.rows])
    curve = " ".join(f"{x:.1f}" for x in after)
    print(
        f"{case} cg_subsample={cg_subsample} curvature_dtype={curvature_dtype} seed={seed}: "
        f"after first {window} {after[:window].mean():.2f}, "
        f"after last {window} {after[-window:].mean():.2f}, before last {window} "
        f"{before[-window:].mean():.2f}, {seconds:.2f} s/iter\n  return_after per iteration: {curve}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--case", choices=["point", "carml"], default="point")
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--window", type=int, default=5, help="iterations averaged at each end")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--cg-subsample", type=float, nargs="+", default=[1.0, 0.2])
    parser.add_argument("--curvature-dtype", default=None, help="e.g. bfloat16 (default: the policy's)")
    args = parser.parse_args()
    th.set_num_threads(1)
    for seed in args.seeds:
        for fraction in args.cg_subsample:
            window = min(args.window, args.iterations)
            run(args.case, fraction, seed, args.iterations, window, args.curvature_dtype)


if __name__ == "__main__":
    main()
