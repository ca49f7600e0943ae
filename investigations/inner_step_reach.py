"""How far does one inner step move a meta-policy? For a MAML / ProMP zip (whatever it adapts: every weight,
ANIL's head or CAVIA's context) and a list of step sizes, on held-out tasks: the norm of the step
|theta' - theta|, the mean change of the deterministic action |mu'(s) - mu(s)| on the states the meta-policy
visited, and the mean return before and after the step. Asked by docs/modules/adapted_parameters.md: CAVIA's
step of 10 on HalfCheetahDir-v0 (the CAVIA paper's size for its MuJoCo tasks) moved the actions a hundredth
of what ANIL's step moved them, and its training lifted nothing.

Usage: ``python investigations/inner_step_reach.py MODEL.zip --env HalfCheetahDir-v0 [--fast-lr 10 100
1000] [--n-tasks 10] [--seed 0]`` (default step: the model's own). One torch thread.
"""

from __future__ import annotations

import argparse

import torch as th

from sb3_maml import MAML, ProMP
from sb3_maml.common.adaptation import adaptation_path
from sb3_maml.common.env_util import make_meta_vec_env
from sb3_maml.common.sampler import Episodes


def mean_return(episodes: Episodes) -> float:
    """The mean over tasks and episodes of the episodes' returns."""
    return float((episodes.rewards * episodes.mask).sum(1).mean())


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("model")
    parser.add_argument("--env", required=True, help="the env id the model was trained on")
    parser.add_argument("--algo", choices=["maml", "promp"], default="maml")
    parser.add_argument("--fast-lr", type=float, nargs="+", default=[None], help="inner step sizes to try")
    parser.add_argument("--n-tasks", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    import meta_rl_envs  # noqa: F401  (registers the benchmark ids)

    algo = MAML if args.algo == "maml" else ProMP
    probe = algo.load(args.model, device="cpu")
    env = make_meta_vec_env(args.env, args.n_tasks, probe.fast_batch_size)
    model = algo.load(args.model, env=env, device="cpu")
    env.seed(args.seed)
    th.manual_seed(args.seed)
    tasks = env.env_method("sample_tasks", args.n_tasks, "test", indices=[0])[0]
    print(
        f"{args.model}: adapted_params={model.adapted_params} context_size={model.context_size} "
        f"own fast_lr={model.fast_lr}; {args.n_tasks} test tasks (seed {args.seed}) x "
        f"{model.fast_batch_size} episodes per step"
    )
    print("fast_lr | step norm | mean |action change| | return before -> after (means over tasks)")
    for fast_lr in args.fast_lr:
        (_, before, episodes), (_, after, adapted_episodes) = adaptation_path(
            model, env, tasks, 1, fast_lr=fast_lr
        )
        assert episodes is not None and adapted_episodes is not None
        step = float((after - before).norm(dim=1).mean())
        # the states the meta-policy visited, every task's own
        obs = th.as_tensor(episodes.obs, dtype=before.dtype).flatten(1, 2)  # [M, T*B, obs]
        mask = th.as_tensor(episodes.mask).flatten(1, 2) > 0
        change = (model.derivatives.mean(after, obs) - model.derivatives.mean(before, obs)).abs().mean(-1)
        moved = float(change[mask].mean())

        label = model.fast_lr if fast_lr is None else fast_lr
        print(
            f"{label:>7g} | {step:10.3f} | {moved:8.4f} | "
            f"{mean_return(episodes):8.1f} -> {mean_return(adapted_episodes):8.1f}"
        )


if __name__ == "__main__":
    main()
