"""Is MAML's adaptation about the layout? Each held-out layout driven by the policy adapted on it, and by
the policy adapted on another layout.

Usage: ``python investigations/cross_adaptation.py MODEL.zip [--n-tasks 100] [--seed 0]``. The evaluation
protocol of ``carml_tools.evaluate`` (the held-out layouts, the meta-policy's 20 sampled episodes per layout,
one inner step, then one deterministic episode per layout), scored three ways: by the meta-policy, by the
policy adapted on the layout itself, and by the policy adapted on the next layout of the list (a fixed
derangement, so no layout keeps its own). If the cross-adapted policy does as well as the own one, the step
carries no information about the layout: it is a task-agnostic correction that the 20 episodes' noise
blurs. Each adapted row pools ``--adaptation-draws`` independent adaptations per layout (default 5, as
``carml_tools.evaluate``), with the layout-clustered interval. One torch thread.
"""

from __future__ import annotations

import argparse

import torch as th

from carml_tools.evaluate import (
    detect_algo,
    episodes_on_tasks,
    held_out_tasks,
    load_model,
    make_eval_env,
    per_task_predictor,
    saved_env_kwargs,
    summarize,
)
from sb3_maml.common.adaptation import adaptation_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--n-tasks", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--adaptation-draws", type=int, default=5)
    args = parser.parse_args()
    if args.adaptation_draws < 1:
        raise ValueError(f"--adaptation-draws must be >= 1, got {args.adaptation_draws}")
    th.set_num_threads(1)
    if detect_algo(args.model) != "maml":
        raise ValueError(f"{args.model} is not a MAML zip")
    model = load_model(args.model, "maml")
    env_kwargs = saved_env_kwargs(args.model)
    tasks = held_out_tasks(args.n_tasks, env_kwargs, args.seed)
    venv = make_eval_env(len(tasks) * model.fast_batch_size, env_kwargs, args.seed)
    th.manual_seed(args.seed)
    theta, draws = None, []
    for _ in range(args.adaptation_draws):  # independent draws of one generator, as the evaluation CLI
        path = list(adaptation_path(model, venv, tasks, 1, model.fast_batch_size, sample_last=False))
        (_, theta, _), (_, adapted, _) = path
        draws.append(adapted)
    venv.close()
    scored = {
        "meta-policy (before)": [theta],
        "adapted on its own layout": draws,
        "adapted on another layout": [adapted.roll(1, dims=0) for adapted in draws],
    }
    print(
        f"{args.model}: {len(tasks)} held-out layouts, deterministic, seed {args.seed}, "
        f"{args.adaptation_draws} adaptation draws"
    )
    for name, params_per_draw in scored.items():
        episodes = [
            e
            for params in params_per_draw
            for e in episodes_on_tasks(per_task_predictor(model.policy, params), tasks, env_kwargs, args.seed)
        ]
        rates = summarize(episodes, name, "maml", "1", len(params_per_draw)).rates
        (success, low, high), collision, timeout = rates["success"], rates["collision"], rates["timeout"]
        print(
            f"  {name:27s} success {success:.0%} [{low:.0%}, {high:.0%}], collision {collision[0]:.0%}, "
            f"time-out {timeout[0]:.0%}"
        )


if __name__ == "__main__":
    main()
