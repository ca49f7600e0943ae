"""Learning benchmark: meta-training curves of MAML-TRPO under different settings, same seeds.

For each ``--cg-subsample`` value and seed it trains a fresh ``MAML`` (second-order, LVC, the issue's
defaults otherwise) for ``--iterations`` meta-iterations and prints, per run, the post-adaptation return
of every meta-iteration (``meta/return_after``, on that iteration's fresh tasks) and a summary line:
the mean of the first and of the last ``--window`` iterations, the mean pre-adaptation return of the
last window, and seconds per meta-iteration. Both runs of a seed see the same tasks at the first
iteration; after that their parameters differ, so their episodes do too.

Cases: ``point`` (the MAML paper's 2-D point navigation, ``meta_rl_envs/navigation.py``, 20 x 20 x 100) and
``carml`` (CarmlNav-v0 with ``normalize_obs`` and ``relative_goal``, 20 x 20 x up to 300).

Usage: ``python benchmarks/learning_maml.py --case point --iterations 20 --seeds 0 1 2
--cg-subsample 1.0 0.2 [--curvature-dtype bfloat16]`` (one torch thread). Other settings as JSON:
``--maml-kwargs '{"max_kl": 0.05, "policy_kwargs": {"log_std_init": -0.5}}'`` and, for ``carml``,
``--env-kwargs '{"collision_penalty": 100}'``; for CarmlNav the summary adds the success rates of the
last window (``meta/success_before|after``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

from carml_tools.log_rows import capture_logs

ROOT = Path(__file__).resolve().parents[1]


def make_env(case: str, env_kwargs: dict):
    if case == "point":
        from meta_rl_envs.navigation import Navigation2DVecEnv

        return Navigation2DVecEnv(400)
    import carml_envs

    return carml_envs.CarmlNavVecEnv(400, **{"normalize_obs": True, "relative_goal": True, **env_kwargs})


def run(
    case: str,
    cg_subsample: float,
    seed: int,
    iterations: int,
    window: int,
    curvature_dtype: str | None,
    maml_kwargs: dict,
    env_kwargs: dict,
) -> None:
    from sb3_maml import MAML
    from sb3_maml.common.callbacks import StopAfterMetaIterations

    model = MAML(
        "MlpPolicy",
        make_env(case, env_kwargs),
        seed=seed,
        cg_subsample=cg_subsample,
        curvature_dtype=curvature_dtype,
        **maml_kwargs,
    )
    capture = capture_logs(model)
    start = time.perf_counter()
    model.learn(10**12, callback=StopAfterMetaIterations(iterations))
    seconds = (time.perf_counter() - start) / max(len(capture.rows), 1)
    after = np.array([r["meta/return_after"] for r in capture.rows])
    before = np.array([r["meta/return_before"] for r in capture.rows])
    curve = " ".join(f"{x:.1f}" for x in after)
    success = ""
    if "meta/success_after" in capture.rows[-1]:
        rates = {
            k: np.mean([r[f"meta/{k}"] for r in capture.rows[-window:]])
            for k in ("success_before", "success_after", "collision_after")
        }
        success = ", ".join(f"{k} last {window} {v:.3f}" for k, v in rates.items()) + ", "
    print(
        f"{case} cg_subsample={cg_subsample} curvature_dtype={curvature_dtype} {json.dumps(maml_kwargs)} "
        f"{json.dumps(env_kwargs)} seed={seed}: "
        f"after first {window} {after[:window].mean():.2f}, "
        f"after last {window} {after[-window:].mean():.2f}, before last {window} "
        f"{before[-window:].mean():.2f}, {success}{seconds:.2f} s/iter\n"
        f"  return_after per iteration: {curve}",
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
    parser.add_argument("--maml-kwargs", type=json.loads, default={}, help="other MAML arguments, JSON")
    parser.add_argument(
        "--env-kwargs", type=json.loads, default={}, help="carml: CarmlNavVecEnv kwargs, JSON"
    )
    args = parser.parse_args()
    th.set_num_threads(1)
    for seed in args.seeds:
        for fraction in args.cg_subsample:
            window = min(args.window, args.iterations)
            run(
                args.case,
                fraction,
                seed,
                args.iterations,
                window,
                args.curvature_dtype,
                args.maml_kwargs,
                args.env_kwargs,
            )


if __name__ == "__main__":
    main()
