"""MAML on ``Navigation2D-v0`` against the MAML paper's reference: train, then adapt on held-out goals.

The MAML paper (Finn et al. 2017, appendix, Table 4: 2-D navigation) reports a mean return of -40.41
before and -11.68 after one policy-gradient step for MAML. This trains ``MAML("MlpPolicy",
"Navigation2D-v0")`` with the library defaults, which are the paper's and pytorch-maml-rl's (20 goals x 20
episodes, fast_lr 0.1, max_kl 0.01, second order), for ``--iterations`` meta-iterations, then reports
``evaluate_adaptation`` on ``--test-tasks`` goals of the test split (``--episodes`` episodes each).

Usage: ``python benchmarks/navigation2d.py [--iterations 300] [--seed 0] [--cg-subsample 0.2
--curvature-dtype bfloat16]`` (one torch thread; the two levers only make the outer step cheaper).
"""

from __future__ import annotations

import argparse
import time

PAPER = {"before": -40.41, "after": -11.68}


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--test-tasks", type=int, default=40)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--cg-subsample", type=float, default=1.0)
    parser.add_argument("--curvature-dtype", default=None)
    args = parser.parse_args()

    from sb3_maml import MAML, evaluate_adaptation

    model = MAML(
        "MlpPolicy",
        "Navigation2D-v0",
        seed=args.seed,
        cg_subsample=args.cg_subsample,
        curvature_dtype=args.curvature_dtype,
    )
    start = time.perf_counter()
    model.learn(n_meta_iterations=args.iterations)
    minutes = (time.perf_counter() - start) / 60
    tasks = model.env.env_method("sample_tasks", args.test_tasks, "test", indices=[0])[0]
    result = evaluate_adaptation(model, tasks, num_steps=(0, 1), n_episodes=args.episodes)
    for k, name in ((0, "before"), (1, "after")):
        row = result[k]
        print(
            f"{name:6s} (k={k}): mean return {row['mean_return']:.2f} (std {row['std_return']:.2f}, "
            f"{row['n_episodes']} episodes); MAML paper {PAPER[name]}"
        )
    steps = model.num_timesteps
    print(f"{args.iterations} meta-iterations in {minutes:.1f} min, seed {args.seed}, {steps} transitions")


if __name__ == "__main__":
    main()
