"""MAML on ``Navigation2D-v0`` against the MAML paper's reference: train, then adapt on held-out goals.

The MAML paper (Finn et al. 2017, appendix, Table 4: 2-D navigation) reports a mean return of -40.41
before and -11.68 after one policy-gradient step for MAML. This trains ``MAML("MlpPolicy",
"Navigation2D-v0")`` with the library defaults, which are the paper's and pytorch-maml-rl's (20 goals x 20
episodes, fast_lr 0.1, max_kl 0.01, second order), for ``--iterations`` meta-iterations, then reports
``evaluate_adaptation`` on ``--test-tasks`` goals of the test split (``--episodes`` episodes each).

``--algo promp`` trains ``ProMP`` instead, at its defaults but for the same 20 goals x 20 episodes, for the
side-by-side on the ProMP page; ``--every N`` prints the training curve (``meta/return_before|after``) with
the transitions and seconds so far, so learning per transition and per hour can be read from two runs.

Usage: ``python benchmarks/navigation2d.py [--algo maml|promp] [--iterations 300] [--seed 0] [--every 25]
[--cg-subsample 0.2 --curvature-dtype bfloat16]`` (one torch thread; the two levers, MAML only, make the
outer step cheaper on CPUs with fast bfloat16).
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
    parser.add_argument("--algo", choices=("maml", "promp"), default="maml")
    parser.add_argument("--every", type=int, default=25, help="print the training curve every N iterations")
    args = parser.parse_args()

    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_maml import MAML, ProMP, evaluate_adaptation

    if args.algo == "promp":
        model: MAML | ProMP = ProMP("MlpPolicy", "Navigation2D-v0", seed=args.seed, meta_batch_size=20)
    else:
        model = MAML(
            "MlpPolicy",
            "Navigation2D-v0",
            seed=args.seed,
            cg_subsample=args.cg_subsample,
            curvature_dtype=args.curvature_dtype,
        )
    start = time.perf_counter()

    class Curve(BaseCallback):
        """Every ``--every`` meta-iterations: the last logged returns, transitions and seconds so far."""

        def _on_rollout_start(self) -> None:
            done = self.model._n_updates
            values = self.model.logger.name_to_value
            if done and done % args.every == 0 and "meta/return_after" in values:
                print(
                    f"iteration {done}: return before {values['meta/return_before']:.2f}, after "
                    f"{values['meta/return_after']:.2f}; {self.model.num_timesteps} transitions, "
                    f"{time.perf_counter() - start:.0f} s",
                    flush=True,
                )

        def _on_step(self) -> bool:
            return True

    model.learn(n_meta_iterations=args.iterations, log_interval=None, callback=Curve())
    minutes = (time.perf_counter() - start) / 60
    tasks = model.env.env_method("sample_tasks", args.test_tasks, "test", indices=[0])[0]
    result = evaluate_adaptation(model, tasks, num_steps=(0, 1), n_episodes=args.episodes)
    for k, name in ((0, "before"), (1, "after")):
        row = result[k]
        print(
            f"{name:6s} (k={k}): mean return {row['mean_return']:.2f} (std {row['std_return']:.2f}, "
            f"{row['n_episodes']} episodes); MAML paper (MAML-TRPO) {PAPER[name]}"
        )
    steps = model.num_timesteps
    print(
        f"{args.algo}: {args.iterations} meta-iterations in {minutes:.1f} min, seed {args.seed}, "
        f"{steps} transitions"
    )


if __name__ == "__main__":
    main()
