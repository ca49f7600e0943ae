"""PEARL's cost against SB3's SAC, side by side in one process: seconds per gradient step on the same
networks and rows (PEARL: ``meta_batch_size`` tasks x ``batch_size`` rows plus the encoder on
``embedding_batch_size`` context rows per task; SAC: one batch of ``meta_batch_size * batch_size`` rows),
and transitions per second of data collection with the same number of envs of the same env (PEARL's
episodes through the task sampler, SAC's ``collect_rollouts``).

The actor and critics read the observation joined with z in PEARL (5 more inputs); otherwise the networks
are the same (``--net-arch``, SAC's default MlpPolicy layout). Rounds alternate PEARL and SAC so that
machine load falls on both alike; the figure is the median over rounds.
Usage: ``OMP_NUM_THREADS=1 python benchmarks/pearl_step.py [--env CarmlNavHiddenGoal-v0] [--rounds 5]
[--steps 50] [--net-arch 128 128] [--meta-batch-size 8] [--batch-size 256] [--n-envs 5]``
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

import carml_envs  # noqa: F401  (registers the CarmlNav ids)
from sb3_maml import PEARL
from sb3_maml.common.env_util import make_meta_vec_env

ENV_KWARGS = {"normalize_obs": True, "relative_goal": True, "collision_penalty": 100.0}


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(
            line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")
        )
    except (OSError, IndexError, subprocess.CalledProcessError):
        return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="CarmlNavHiddenGoal-v0")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=50, help="gradient steps per round")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[128, 128])
    parser.add_argument("--meta-batch-size", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--n-envs", type=int, default=5)
    parser.add_argument("--collect-steps", type=int, default=4000, help="transitions collected per round")
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = args.meta_batch_size * args.batch_size
    pearl = PEARL(
        "MlpPolicy", make_meta_vec_env(args.env, 1, args.n_envs, ENV_KWARGS),
        n_train_tasks=args.meta_batch_size,
        n_initial_steps=1000, batch_size=args.batch_size, meta_batch_size=args.meta_batch_size,
        n_tasks_sample=args.n_envs, buffer_size=20_000, gradient_steps=args.steps,
        policy_kwargs={"net_arch": args.net_arch, "encoder_arch": args.net_arch}, seed=0,
    )  # fmt: skip
    pearl.learn(1)  # the initial collection: buffers to sample from
    sac = SAC(
        "MlpPolicy", make_meta_vec_env(args.env, 1, args.n_envs, ENV_KWARGS), batch_size=rows,
        learning_starts=0, buffer_size=100_000, policy_kwargs={"net_arch": args.net_arch}, seed=0,
    )  # fmt: skip
    sac.learn(2000)  # a filled buffer (and SB3's logger set up)
    callback = sac._init_callback(CallbackList([]))
    pearl_callback = pearl._init_callback(CallbackList([]))
    times: dict[str, list[float]] = {"pearl_step": [], "sac_step": [], "pearl_collect": [], "sac_collect": []}
    ids = np.arange(min(args.n_envs, args.meta_batch_size))
    for _ in range(args.rounds):
        start = time.perf_counter()
        pearl.train(args.steps, args.batch_size)
        times["pearl_step"].append((time.perf_counter() - start) / args.steps)
        start = time.perf_counter()
        sac.train(args.steps, rows)
        times["sac_step"].append((time.perf_counter() - start) / args.steps)
        before, start = pearl.num_timesteps, time.perf_counter()
        pearl._collect(
            ids, args.collect_steps // len(ids), posterior=True, to_context=True, callback=pearl_callback
        )
        times["pearl_collect"].append((pearl.num_timesteps - before) / (time.perf_counter() - start))
        before, start = sac.num_timesteps, time.perf_counter()
        frequency = TrainFreq(args.collect_steps // args.n_envs, TrainFrequencyUnit.STEP)
        sac.collect_rollouts(sac.env, callback, frequency, sac.replay_buffer, learning_starts=0)  # type: ignore[arg-type]
        times["sac_collect"].append((sac.num_timesteps - before) / (time.perf_counter() - start))
    med = {name: float(np.median(values)) for name, values in times.items()}
    load = os.getloadavg()[0]  # other processes share the cores when this is above ~1
    print(f"CPU: {cpu_name()}; torch threads 1; load average {load:.1f} at the end; {args.env}, nets "
          f"{args.net_arch}, {args.n_envs} envs; median of {args.rounds} alternating rounds")  # fmt: skip
    print(f"gradient step, {args.meta_batch_size} tasks x {args.batch_size} rows = {rows} rows:")
    print(f"  PEARL {1000 * med['pearl_step']:.1f} ms, SAC {1000 * med['sac_step']:.1f} ms, "
          f"ratio {med['pearl_step'] / med['sac_step']:.2f}")  # fmt: skip
    print("collection, transitions per second:")
    print(f"  PEARL {med['pearl_collect']:.0f}, SAC {med['sac_collect']:.0f}, "
          f"ratio {med['pearl_collect'] / med['sac_collect']:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
