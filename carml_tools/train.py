"""``make train``: a short MAML-TRPO meta-training run on CarmlNav-v0 (TensorBoard logs + a zip).

The default is small enough for about a minute on 2 CPU cores (10 tasks x 10 episodes, 5 meta-iterations
worth of transitions); the flags scale it up to the paper's 20 x 20 and 200 meta-iterations.
Example: ``python -m carml_tools.train --meta-batch-size 20 --fast-batch-size 20 --iterations 200``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch as th


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="CarmlNav-v0", help="env id (with the task API)")
    parser.add_argument("--iterations", type=int, default=5, help="meta-iterations (at the horizon's length)")
    parser.add_argument("--meta-batch-size", type=int, default=10, help="tasks per meta-iteration")
    parser.add_argument("--fast-batch-size", type=int, default=10, help="episodes per task and step")
    parser.add_argument("--num-inner-steps", type=int, default=1)
    parser.add_argument("--fast-lr", type=float, default=0.1)
    parser.add_argument("--max-kl", type=float, default=0.01)
    parser.add_argument("--inner-loss", choices=["lvc", "reinforce"], default="lvc")
    parser.add_argument("--first-order", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--logdir", default="runs", help="TensorBoard log folder")
    parser.add_argument("--out", default=None, help="checkpoint path (default: LOGDIR/maml_<env>.zip)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: docs/misc/benchmarks.md)")
    args = parser.parse_args(argv)
    if args.iterations < 1:
        parser.error("--iterations must be >= 1")
    th.set_num_threads(args.threads)

    from sb3_maml import MAML, StopAfterMetaIterations
    from sb3_maml.common.memory import ReleaseFreedMemory, keep_freed_memory
    from sb3_maml.common.sampler import episode_step_limit

    keep_freed_memory()

    model = MAML(
        "MlpPolicy",
        args.env,
        fast_lr=args.fast_lr,
        num_inner_steps=args.num_inner_steps,
        meta_batch_size=args.meta_batch_size,
        fast_batch_size=args.fast_batch_size,
        max_kl=args.max_kl,
        first_order=args.first_order,
        inner_loss=args.inner_loss,
        tensorboard_log=args.logdir,
        seed=args.seed,
        verbose=1,
    )
    # Upper bound of transitions per meta-iteration (every episode a whole horizon long); the callback
    # stops at exactly --iterations, since only real transitions count and episodes end early.
    assert model.env is not None  # built from args.env
    horizon = episode_step_limit(model.env)
    per_iteration = (args.num_inner_steps + 1) * args.meta_batch_size * args.fast_batch_size * horizon
    start = time.perf_counter()
    model.learn(
        args.iterations * per_iteration,
        callback=[StopAfterMetaIterations(args.iterations), ReleaseFreedMemory()],
        tb_log_name=f"MAML_{args.env.split(':')[-1]}",
    )
    out = Path(args.out) if args.out else Path(args.logdir) / f"maml_{args.env.split(':')[-1]}.zip"
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    print(f"trained {model._n_updates} meta-iterations, {model.num_timesteps} transitions in "
          f"{time.perf_counter() - start:.0f} s")  # fmt: skip
    print(f"TensorBoard logs: {model.logger.get_dir()}  (tensorboard --logdir {args.logdir})")
    print(f"checkpoint: {out}")


if __name__ == "__main__":
    main()
