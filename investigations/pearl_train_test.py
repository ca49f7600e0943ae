"""Does a shipped PEARL agent on a CarmlNav family score as well on held-out tasks as on its own training
tasks, or has it fitted its fixed set of ``n_train_tasks``? ``evaluate_adaptation`` (the shared protocol:
sampled actions, z from the posterior of the context episodes before) on the tasks the zip trained on and
on as many tasks of the test split, after 0..k context episodes. Asked by docs/misc/hidden_tasks.md
(PEARL on the hidden goal, with the goal shown).

Usage: ``OMP_NUM_THREADS=1 python investigations/pearl_train_test.py
trained_agents/pearl/CarmlNavHiddenGoal-v0_3/CarmlNavHiddenGoal-v0.zip``.
"""

from __future__ import annotations

import argparse

import torch as th

from carml_envs import CarmlNavVecEnv
from carml_tools.evaluate import held_out_tasks, wilson_interval
from carml_tools.run_files import saved_env_kwargs
from sb3_maml import PEARL, evaluate_adaptation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a PEARL zip of a CarmlNav family")
    parser.add_argument("--num-steps", type=int, nargs="+", default=[0, 1], help="context episodes")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    kwargs = saved_env_kwargs(args.model)
    model = PEARL.load(args.model, env=CarmlNavVecEnv(5, **kwargs), device="cpu")
    if not model.train_tasks:
        raise SystemExit(f"{args.model}: the zip holds no training tasks")
    train = list(model.train_tasks)
    test = held_out_tasks(len(train), kwargs, args.seed)
    print(f"{args.model}: sampled episodes, one per task and stage; success rate [95 % Wilson]")
    for name, tasks in (("training tasks", train), ("held-out tasks", test)):
        model.set_random_seed(args.seed)
        result = evaluate_adaptation(model, tasks, num_steps=args.num_steps)
        parts = []
        for k, row in sorted(result.items()):
            n = int(row["n_episodes"])
            low, high = wilson_interval(round(row["success_rate"] * n), n)
            parts.append(f"k={k}: {100 * row['success_rate']:.1f} % [{100 * low:.1f}, {100 * high:.1f}]")
        rates = ", ".join(parts)
        print(f"  {len(tasks)} {name}: {rates}")


if __name__ == "__main__":
    main()
