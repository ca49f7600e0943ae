"""MAML or ProMP on a standard meta-RL benchmark of ``meta_rl_envs`` at a zoo recipe's settings, for a
budget that fits, then adaptation on held-out tasks: the figures docs/guide/meta_rl_benchmarks.md sets beside
the papers', and ProMP against MAML at equal wall time (docs/modules/promp.md).

Trains the recipe's algorithm (its name's first word: ``maml_...`` or ``promp_...``) with the settings of
``zoo_hparams/<recipe>.yml`` for ``--iterations`` meta-iterations, or until ``--minutes`` of wall time have
passed (the iteration under way is finished), data-parallel on ``--ranks``
ranks under torchrun, one thread each. It prints the training curve (``meta/return_before`` and
``meta/return_after`` with the transitions and seconds so far, every ``--every`` iterations, rank 0's log)
and then ``evaluate_adaptation`` on ``--test-tasks`` tasks of the test split (``fast_batch_size`` episodes
each, after each of ``--num-steps`` inner steps; default 0 and 1), each mean return with its 95 % interval
over the test tasks. ``--model ZIP`` evaluates a trained zip (``make reproduce``'s run or a checkpoint of
it) the same way instead of training; a ``pearl_...`` recipe takes only ``--model`` (PEARL trains with
``make reproduce``), and its rows count context episodes (``PEARL.posterior_path``: one episode per task and
stage, z sampled from the posterior of the episodes before) where MAML's count inner steps.

Usage: ``python benchmarks/meta_rl_reference.py --recipe maml_halfcheetah_vel --iterations 100 --ranks 2``;
``--recipe promp_halfcheetah_vel --minutes 20 --ranks 2``; ``--recipe maml_halfcheetah_vel --model
logs/maml_halfcheetah_vel/maml/HalfCheetahVel-v0_1/HalfCheetahVel-v0.zip --num-steps 0 1 2 3``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import yaml

from carml_tools.log_rows import LogRows, capture_logs
from carml_tools.torchrun import run_ranks

ROOT = Path(__file__).resolve().parents[1]
SKIP = {"n_timesteps", "policy", "n_envs", "callback", "env_kwargs", "policy_kwargs"}


def recipe(name: str) -> tuple[str, dict, dict, dict]:
    """(env id, MAML kwargs, policy kwargs, env kwargs) of a zoo YAML."""
    with (ROOT / "zoo_hparams" / f"{name}.yml").open() as f:
        ((env_id, settings),) = [(k, v) for k, v in yaml.safe_load(f).items() if k != "recipe"]
    import torch.nn as nn

    policy_kwargs = eval(settings.get("policy_kwargs", "{}"), {"dict": dict, "nn": nn})  # noqa: S307 (our YAML)
    kwargs = {k: v for k, v in settings.items() if k not in SKIP}
    return env_id, kwargs, policy_kwargs, settings.get("env_kwargs") or {}


def worker(args: argparse.Namespace) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_maml import MAML, PEARL, ProMP, evaluate_adaptation
    from sb3_maml.common.env_util import make_meta_vec_env

    class StopAfterMinutes(BaseCallback):
        """Stop once the wall time is spent, decided at an iteration's start (rank 0 alone runs callbacks
        and tells the others when to stop)."""

        spent = False

        def _on_rollout_start(self) -> None:
            self.spent = time.perf_counter() - start > 60 * args.minutes

        def _on_step(self) -> bool:
            return not self.spent

    env_id, kwargs, policy_kwargs, env_kwargs = recipe(args.recipe)
    cls = {"maml": MAML, "promp": ProMP, "pearl": PEARL}[args.recipe.split("_")[0]]
    if args.model:  # the recipe's env, and the zip's policy and settings
        n_envs = kwargs.get("n_tasks_sample", 1) if cls is PEARL else kwargs.get("fast_batch_size", 20)
        env = make_meta_vec_env(env_id, 1, n_envs, env_kwargs)
        # Python's, numpy's and torch's generators and the env's (applied at the reset): the same test tasks
        # and episodes on every evaluation of a zip.
        model = cls.load(args.model, env=env, device="cpu")
        model.set_random_seed(args.seed)
        env.reset()
        rows, minutes = LogRows(), 0.0
    else:
        model = cls(
            "MlpPolicy", env_id, policy_kwargs=policy_kwargs, env_kwargs=env_kwargs, seed=args.seed, **kwargs
        )
        start = time.perf_counter()
        rows = capture_logs(model, clock=lambda: time.perf_counter() - start)
        callback = StopAfterMinutes() if args.minutes else None
        model.learn(n_meta_iterations=args.iterations or (10**6 if args.minutes else 100), callback=callback)
        minutes = (time.perf_counter() - start) / 60
    if int(os.environ.get("RANK", "0")) != 0:
        return
    env = model.get_env()
    tasks = env.env_method("sample_tasks", args.test_tasks, "test", indices=[0])[0]
    result = evaluate_adaptation(model, tasks, num_steps=args.num_steps)
    curve = [
        (
            i + 1,
            r.get("time/total_timesteps"),
            r["seconds"],
            r.get("meta/return_before"),
            r.get("meta/return_after"),
        )
        for i, r in enumerate(rows.rows)
    ]
    print("RESULT " + json.dumps({"minutes": minutes, "curve": curve, "test": result}), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--recipe", default="maml_halfcheetah_vel")
    parser.add_argument(
        "--iterations", type=int, default=None, help="meta-iterations (100 without --minutes)"
    )
    parser.add_argument("--minutes", type=float, default=None, help="or a wall-time budget (minutes)")
    parser.add_argument("--ranks", type=int, default=1)
    parser.add_argument("--test-tasks", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument(
        "--num-steps",
        type=int,
        nargs="+",
        default=[0, 1],
        help="inner steps (PEARL: context episodes) to evaluate",
    )
    parser.add_argument("--model", default=None, help="evaluate this zip instead of training")
    args = parser.parse_args()
    if args.model and (args.iterations or args.minutes or args.ranks != 1):
        parser.error("--model evaluates a trained zip: it takes no --iterations, --minutes or --ranks")
    if args.recipe.startswith("pearl_") and not args.model:
        parser.error("a pearl_ recipe trains with make reproduce: pass --model ZIP to evaluate one")
    if args.worker:
        worker(args)
        return
    result = run_ranks(args.ranks, [__file__, "--worker", *sys.argv[1:]])
    if args.model:
        print(f"{args.recipe}: {args.model}")
    else:
        budget = f"{len(result['curve'])} meta-iterations on {args.ranks} rank(s)"
        print(f"{args.recipe}: {budget}, {result['minutes']:.1f} min")
    for i, steps, seconds, before, after in result["curve"]:
        if i % args.every == 0 or i == len(result["curve"]):
            print(
                f"  iteration {i:4d}: return before {before:9.2f}, after {after:9.2f}"
                f"  ({steps:.3g} transitions, {seconds / 60:.1f} min)"
            )
    test = {int(k): v for k, v in result["test"].items()}
    episodes = test[min(test)]["n_episodes"]
    print(f"test split, {args.test_tasks} tasks ({episodes} episodes a row), mean return [95 % over tasks]:")
    unit = "context episode(s)" if args.recipe.startswith("pearl_") else "step(s)"
    for k, row in sorted(test.items()):
        interval = f"[{row['return_low']:.2f}, {row['return_high']:.2f}]"
        line = f"  after {k} {unit}: {row['mean_return']:.2f} {interval}"
        if row.get("success_rate") == row.get("success_rate"):  # not NaN: the env reports success
            line += f", success rate {row['success_rate']:.3f}"
        print(line)


if __name__ == "__main__":
    main()
