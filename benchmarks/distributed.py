"""Data-parallel MAML: seconds per meta-iteration on 1 and N ranks (same run), peak RSS per rank, the
measured all-reduce cost, and a scaling model for more ranks.

The case (``--case``) is CarmlNav-v0 at the CARML paper's scale (20 tasks x 20 episodes x up to 300
steps) or ``point``, the MAML paper's 2-D navigation at pytorch-maml-rl's settings (20 x 20 x 100,
fast_lr 0.1, max_kl 0.01: MAML's defaults), or ``halfcheetah`` (HalfCheetahVel-v0, its 20 envs stepped
one at a time in SB3's DummyVecEnv, or with ``--vec-env subproc`` one process each in SubprocVecEnv;
``--meta-batch-size 40`` is the MAML paper's 40 x 20 x 200), or ``ml1`` (MetaWorldML1-v0 reach-v3;
``--fast-batch-size 10`` is garage's 20 x 10 x 500); second order, exact curvature
(``cg_subsample=1.0``), each rank one torch thread and its own VecEnv (batched ones: its tasks x 20
slots), launched by torchrun exactly as a user script would be.
Every world size runs the same seed, hence the same episodes; a warm-up iteration is not timed.

The scaling model: a meta-iteration's work is per task (sampling, inner step, gradient and
Hessian-vector products, line search), so W ranks take t_1 * ceil(M / W) / M of it, plus its
collectives. The gradient and each conjugate-gradient product are summed in task order
(``Ranks.task_sum``): an all-gather of the M per-task parameter vectors (M * b bytes in all) and a small
all-reduce of the row counts; about ``SCALAR_COLLECTIVES`` small collectives more (phase counts and
shapes, losses, line-search trials, statistics). A ring all-reduce of b bytes on W ranks costs about
2 (W - 1) a + 2 (W - 1) / W * b / B and a ring all-gather of n bytes in all (W - 1) a + (W - 1) / W * n / B,
with the latency a and bandwidth B fitted to the 2-rank all-reduce measurements here (loopback: across
machines a is larger; pass ``--latency-us`` / ``--gbps`` for your network).

Usage: ``python benchmarks/distributed.py [--case carml|point] [--worlds 1 2] [--iterations 3]
[--meta-batch-size 20]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from pathlib import Path

from carml_tools.torchrun import run_ranks

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "carml": "CarmlNav-v0",
    "point": "Navigation2D-v0",
    "halfcheetah": "HalfCheetahVel-v0",
    "ml1": "MetaWorldML1-v0",
}
ENV_KWARGS = {"ml1": {"task_name": "reach-v3"}}
SCALAR_COLLECTIVES = 10  # 2 phase syncs, kept count, surrogate, ~3 line-search trials, stats, drops, tasks
CG_ITERS = 10


def worker(args: argparse.Namespace) -> None:
    import torch as th
    import torch.distributed as dist

    from sb3_maml import MAML
    from sb3_maml.common.memory import ReleaseFreedMemory, keep_freed_memory

    keep_freed_memory()  # as benchmarks/meta_iteration.py and make train do
    vec_env_cls = None
    if args.vec_env == "subproc":
        from stable_baselines3.common.vec_env import SubprocVecEnv

        vec_env_cls = SubprocVecEnv
    model = MAML(
        "MlpPolicy",
        CASES[args.case],
        vec_env_cls=vec_env_cls,
        env_kwargs=ENV_KWARGS.get(args.case),
        meta_batch_size=args.meta_batch_size,
        fast_batch_size=args.fast_batch_size,
        cg_subsample=1.0,
        cg_iters=CG_ITERS,
        seed=0,
        torch_threads=1,
    )
    model.learn(
        n_meta_iterations=1, callback=ReleaseFreedMemory()
    )  # warm-up (allocations, first-touch pages)
    start = time.perf_counter()
    model.learn(n_meta_iterations=args.iterations, reset_num_timesteps=False, callback=ReleaseFreedMemory())
    seconds = (time.perf_counter() - start) / args.iterations
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    n_params = model.policy.get_flat_actor_params().numel()
    result = {"seconds": seconds, "rss_mb": [rss_mb], "n_params": n_params}
    if dist.is_initialized():
        world = dist.get_world_size()
        rss = [None] * world
        dist.all_gather_object(rss, rss_mb)
        result["rss_mb"] = rss
        for name, numel in (("allreduce_params_s", n_params), ("allreduce_scalar_s", 2)):
            x = th.ones(numel)
            for _ in range(20):
                dist.all_reduce(x)
            dist.barrier()
            t0 = time.perf_counter()
            for _ in range(args.allreduce_repeats):
                dist.all_reduce(x)
            result[name] = (time.perf_counter() - t0) / args.allreduce_repeats
    if int(os.environ.get("RANK", "0")) == 0:
        print("RESULT " + json.dumps(result), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--worlds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--case", choices=sorted(CASES), default="carml")
    parser.add_argument(
        "--vec-env", choices=["auto", "subproc"], default="auto", help="subproc: SB3's SubprocVecEnv per rank"
    )
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--meta-batch-size", type=int, default=20)
    parser.add_argument("--fast-batch-size", type=int, default=20)
    parser.add_argument("--allreduce-repeats", type=int, default=200)
    parser.add_argument("--latency-us", type=float, default=None, help="per-hop latency for the model")
    parser.add_argument("--gbps", type=float, default=None, help="link bandwidth (Gbit/s) for the model")
    parser.add_argument("--predict", type=int, nargs="+", default=[8, 32, 64])
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    scale = (
        f"{args.meta_batch_size} tasks x {args.fast_batch_size} episodes, exact curvature, 1 thread per rank"
    )
    print(f"{CASES[args.case]}, {scale}, {args.vec_env} VecEnv")
    if 1 not in args.worlds:
        raise ValueError("--worlds must include 1, the baseline")
    results = {w: run_ranks(w, [__file__, "--worker", *sys.argv[1:]]) for w in args.worlds}
    base = results[1]
    for w, r in results.items():
        rss = ", ".join(f"{x:.0f}" for x in r["rss_mb"])
        speedup = base["seconds"] / r["seconds"]
        print(f"ranks {w}: {r['seconds']:.2f} s/iter, speed-up {speedup:.2f}x, peak RSS per rank {rss} MB")
    multi = [r for w, r in results.items() if w > 1]
    if not multi:
        return
    measured = multi[0]
    n_bytes = 4 * measured["n_params"]
    # 2 ranks: scalar = 2a, params = 2a + b / B.
    latency = measured["allreduce_scalar_s"] / 2 if args.latency_us is None else args.latency_us * 1e-6
    per_byte = max(measured["allreduce_params_s"] - 2 * latency, 0.0) / n_bytes
    if args.gbps is not None:
        per_byte = 8 / (args.gbps * 1e9)
    print(
        f"all-reduce, 2 ranks: {1e6 * measured['allreduce_params_s']:.0f} us for {measured['n_params']} "
        f"floats, {1e6 * measured['allreduce_scalar_s']:.0f} us for 2; model latency {1e6 * latency:.1f} us, "
        f"{n_bytes * per_byte * 1e6:.0f} us per parameter vector of transfer"
    )
    t1 = base["seconds"]  # one rank's work on the whole meta-batch
    for w in args.predict:
        tasks = max(args.meta_batch_size, w)
        compute = t1 * math.ceil(tasks / w) / args.meta_batch_size
        ring = 2 * (w - 1) * latency
        gather = (w - 1) * latency + (w - 1) / w * tasks * n_bytes * per_byte
        comm = (1 + CG_ITERS) * (gather + ring) + SCALAR_COLLECTIVES * ring
        print(
            f"predicted, {w} ranks, {tasks} tasks: {compute + comm:.2f} s/iter "
            f"({compute:.2f} s compute, {1e3 * comm:.1f} ms collectives)"
        )


if __name__ == "__main__":
    main()
