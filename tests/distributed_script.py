"""A user's MAML script, run by tests/test_distributed.py on 1 or 2 ranks (torchrun or by hand).

python distributed_script.py OUT_DIR N_ENVS [--die-at-step N]: trains 2 meta-iterations on point
navigation and writes OUT_DIR/rank<r>.npz (actor and critic parameters, num_timesteps), and at exit
OUT_DIR/rank<r>.exit: whether the process group still existed after the library's exit handler. With
--die-at-step, rank 1 exits abruptly at that env step (a crashed rank).
"""

from __future__ import annotations

import argparse
import atexit
import os
from pathlib import Path

import numpy as np
import torch as th
import torch.distributed as dist
from stable_baselines3.common.callbacks import BaseCallback

from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML, ProMP


class DrawsFromTheGlobalRNG(BaseCallback):
    """A callback (rank 0 runs callbacks) that moves the global torch generator, as a stochastic
    evaluation would: training must not depend on it, or the ranks drift apart."""

    def _on_rollout_start(self) -> None:
        th.rand(3)

    def _on_step(self) -> bool:
        return True


class DyingVecEnv(Navigation2DVecEnv):
    """Point navigation that kills its process at env step ``die_at`` (as a segfault would)."""

    def __init__(self, n_envs: int, die_at: int) -> None:
        super().__init__(n_envs)
        self.die_at, self.steps = die_at, 0

    def step_wait(self):
        self.steps += 1
        if self.steps >= self.die_at:
            os._exit(3)
        return super().step_wait()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("out", type=Path)
    parser.add_argument("n_envs", type=int)
    parser.add_argument("--die-at-step", type=int, default=None)
    parser.add_argument("--algo", choices=("maml", "promp"), default="maml")
    args = parser.parse_args()
    rank = int(os.environ.get("RANK", "0"))
    # Registered before the model makes the group, so it runs after the library's handler (atexit is LIFO).
    atexit.register(lambda: (args.out / f"rank{rank}.exit").write_text(str(dist.is_initialized())))
    env = Navigation2DVecEnv(args.n_envs)
    if args.die_at_step is not None and rank == 1:
        env = DyingVecEnv(args.n_envs, args.die_at_step)
    shared = dict(
        meta_batch_size=4,
        fast_batch_size=3,
        baseline="value_net",  # the fit on every rank's steps, gathered
        vf_batch_size=64,  # several minibatches per epoch: their shuffle must be the same on every rank
        policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[16])),
        tensorboard_log=str(args.out / "tb"),
        seed=7,
    )
    if args.algo == "promp":  # the objective's task sums, Adam on every rank, the penalty's adaptation
        model: MAML | ProMP = ProMP("MlpPolicy", env, n_epochs=2, adaptive_inner_kl_penalty=True, **shared)
    else:
        model = MAML(
            "MlpPolicy",
            env,
            cg_subsample=0.5,  # per-task curvature subsets
            learn_fast_lr=True,  # Meta-SGD's step-size gradient, summed over ranks
            **shared,  # at the default cg_damping (1e-5), where the conjugate gradient amplifies rounding
        )
    model.learn(n_meta_iterations=3 if args.die_at_step else 2, callback=DrawsFromTheGlobalRNG())
    model.save(args.out / "model.zip")
    params = th.cat([t.flatten() for t in model.policy.state_dict().values()]).numpy()
    np.savez(args.out / f"rank{rank}.npz", params=params, num_timesteps=model.num_timesteps)


if __name__ == "__main__":
    main()
