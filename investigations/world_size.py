"""How far apart runs of one seed end at different world sizes, and why: the promise that DESIGN.md's
data-parallel contract makes, measured at MAML's defaults.

Every setup trains ``--iterations`` meta-iterations of second-order MAML on point navigation
(``Navigation2D-v0``, 4 tasks x 3 episodes, value-net baseline, the test suite's
``tests/distributed_script.py`` settings) from seed 7, and records the actor-and-critic parameters after
each meta-iteration:

- ``1 rank, 12 slots``: the reference;
- ``1 rank, 4 slots``: the same process count, its episodes sampled in rounds (other matmul shapes);
- ``2 ranks, 6 slots``: torchrun, tasks split in two blocks;
- ``1 rank, MKL_CBWR=COMPATIBLE``: the reference's layout on MKL's SSE2 code path (what another CPU does).

Each row prints the relative L2 distance of its parameters from the reference after each iteration, once
at the default ``cg_damping=1e-5`` and once at 0.1. If the world size were the cause, the 2-rank row would
stand apart; if rounding is (each setup sums the same numbers in another order, and the conjugate
gradient on a nearly singular KL Hessian amplifies it), all three rows diverge alike.

Usage: ``python investigations/world_size.py [--iterations 10]``. One torch thread per rank.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from carml_tools.torchrun import run_ranks


def worker(args: argparse.Namespace) -> None:
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from meta_rl_envs.navigation import Navigation2DVecEnv
    from sb3_maml import MAML

    def flat(model: MAML) -> list[float]:
        return th.cat([t.flatten() for t in model.policy.state_dict().values()]).tolist()

    class Record(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.params: list[list[float]] = []

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps > 0:  # the parameters the previous meta-iteration left
                self.params.append(flat(self.model))

        def _on_step(self) -> bool:
            return True

    model = MAML(
        "MlpPolicy",
        Navigation2DVecEnv(args.slots),
        meta_batch_size=4,
        fast_batch_size=3,
        baseline="value_net",
        policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[16])),
        cg_damping=args.cg_damping,
        seed=7,
    )
    record = Record()
    model.learn(n_meta_iterations=args.iterations, callback=record)
    record.params.append(flat(model))
    if int(os.environ.get("RANK", "0")) == 0:
        print("RESULT " + json.dumps({"params": record.params}), flush=True)


def run(slots: int, world: int, cg_damping: float, iterations: int, **env: str) -> np.ndarray:
    """Parameters after each meta-iteration [iterations, P] of one setup, launched as
    ``benchmarks/distributed.py`` launches its ranks (torchrun for more than one), with ``env`` set."""
    script = [__file__, "--worker", "--slots", str(slots), "--cg-damping", str(cg_damping)]
    script += ["--iterations", str(iterations)]
    saved = {name: os.environ.get(name) for name in env}
    os.environ.update(env)
    try:
        return np.asarray(run_ranks(world, script)["params"])
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name)
            else:
                os.environ[name] = value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--slots", type=int, default=12, help=argparse.SUPPRESS)
    parser.add_argument("--cg-damping", type=float, default=1e-5, help=argparse.SUPPRESS)
    parser.add_argument("--iterations", type=int, default=10)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    setups = {
        "1 rank, 4 slots": (4, 1, {}),
        "2 ranks, 6 slots": (6, 2, {}),
        "1 rank, MKL_CBWR=COMPATIBLE": (12, 1, {"MKL_CBWR": "COMPATIBLE"}),
    }
    for damping in (1e-5, 0.1):
        print(f"cg_damping={damping:g}: relative L2 distance from 1 rank, 12 slots, after iteration 1..")
        ref = run(12, 1, damping, args.iterations)
        for name, (slots, world, env) in setups.items():
            params = run(slots, world, damping, args.iterations, **env)
            rel = np.linalg.norm(params - ref, axis=1) / np.linalg.norm(ref, axis=1)
            print(f"  {name:28s} " + " ".join(f"{r:.1e}" for r in rel))


if __name__ == "__main__":
    main()
