"""Seconds per MAML-TRPO meta-iteration, split into sampling / inner / outer, against bare env stepping.

Cases (second-order, LVC inner loss, TRPO max_kl 0.01, cg_iters 10, cg_damping 1e-5, line search 15/0.8):
- ``point``: the MAML paper's 2-D point navigation with pytorch-maml-rl's settings, 20 tasks x 20
  episodes x 100 steps, fast_lr 0.1 (``meta_rl_envs/navigation.py``, 400 points stepped by one numpy VecEnv).
- ``carml``: the CARML paper's scale on CarmlNav-v0, 20 tasks x 20 episodes x up to 300 steps, in one
  ``CarmlNavVecEnv(400)``.

"bare" is the same number of vector steps of the same VecEnv with uniform random actions; "ratio" is
meta-iteration time / bare time, "sampling_ratio" the sampling part (collection, baseline, GAE) / bare.
The sampling part is split further into the env's own step time inside the sampler ("env"), the
sampler's overhead around it ("collect", policy forward and bookkeeping) and "process" (linear
baseline fit, GAE, packing). Every case runs with exact curvature and with ``cg_subsample=0.2``
(curvature of the conjugate gradient on 20% of each task's episodes; gradient and line search on all of
them), each with the products in float32, in bfloat16 and in what ``curvature_dtype="auto"`` (MAML's
default) chooses on this machine, printed as ``auto -> float32`` or ``auto -> bfloat16``. Process CPU
seconds are printed too: on a shared machine they are less disturbed by other load than wall-clock seconds.
Each run is its own process so that its peak RSS is its own.
Usage: ``OMP_NUM_THREADS=1 python benchmarks/meta_iteration.py [--case point|carml] [--cg-subsample F]
[--curvature-dtype float32|bfloat16|auto] [--adapted-params all|head|context --context-size C]
[--iterations N] [--no-malloc-tuning] [--device cuda]`` (by default the benchmark calls
``sb3_maml.common.memory.keep_freed_memory``; ``--device cuda`` keeps the envs on the CPU and puts the
policy, the inner and the outer step on the GPU; ``--adapted-params`` times ANIL's or CAVIA's inner step
in place of MAML's).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from carml_tools.log_rows import capture_logs

ROOT = Path(__file__).resolve().parents[1]


def run_case(
    case: str,
    iterations: int,
    threads: int,
    malloc_tuning: bool,
    cg_subsample: float,
    curvature_dtype: str | None,
    device: str = "cpu",
    adapted_params: str = "all",
    context_size: int = 0,
) -> None:
    import torch as th

    from sb3_maml import MAML
    from sb3_maml.common.memory import ReleaseFreedMemory, keep_freed_memory

    th.set_num_threads(threads)
    tuned = keep_freed_memory() if malloc_tuning else False
    if case == "point":
        from meta_rl_envs.navigation import Navigation2DVecEnv

        env = Navigation2DVecEnv(400)
    else:
        import carml_envs

        env = carml_envs.CarmlNavVecEnv(400)

    model = MAML(
        "MlpPolicy",
        env,
        seed=0,
        cg_subsample=cg_subsample,
        curvature_dtype=curvature_dtype,
        torch_threads=threads,
        device=device,
        adapted_params=adapted_params,
        context_size=context_size,
    )
    capture = capture_logs(model)
    start = time.perf_counter()
    model.learn(
        1, callback=ReleaseFreedMemory()
    )  # warm-up iteration (allocator, first-call overheads): not reported
    warm = time.perf_counter() - start
    spent = {"env": 0.0, "process": 0.0}

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            result = fn(*args, **kwargs)
            spent[name] += time.perf_counter() - start
            return result

        return wrapper

    env.step = timed("env", env.step)  # instance attributes: only this benchmark's objects
    if hasattr(env, "step_subset"):  # what the sampler steps running episodes with
        env.step_subset = timed("env", env.step_subset)
    model.process_episodes = timed("process", model.process_episodes)
    totals = []
    cpu_start = time.process_time()
    for _ in range(iterations):
        steps_before = model.num_timesteps
        start = time.perf_counter()
        model.learn(1, reset_num_timesteps=False, callback=ReleaseFreedMemory())
        totals.append((time.perf_counter() - start, model.num_timesteps - steps_before))
    cpu = (time.process_time() - cpu_start) / iterations
    env_s, process_s = spent["env"] / iterations, spent["process"] / iterations
    rows = capture.rows[1:]
    seconds = float(np.mean([t for t, _ in totals]))
    vec_steps = int(np.mean([n for _, n in totals])) // env.num_envs
    env.reset()
    rng = np.random.default_rng(0)
    start, cpu_bare_start = time.perf_counter(), time.process_time()
    for _ in range(vec_steps):
        env.step(rng.uniform(-1, 1, (env.num_envs, *env.action_space.shape)).astype(np.float32))
    bare, cpu_bare = time.perf_counter() - start, time.process_time() - cpu_bare_start
    split = {k: float(np.mean([r[f"time/{k}_s"] for r in rows])) for k in ("sample", "inner", "outer")}
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    line_search = ", ".join(str(r["train/line_search_steps"]) for r in rows)
    collect_s = split["sample"] - env_s - process_s
    label = "exact curvature" if cg_subsample == 1.0 else f"cg_subsample={cg_subsample}"
    if curvature_dtype == "auto":  # what it chose on this machine (None: the policy's dtype)
        chosen = model.resolved_curvature_dtype or str(model.policy.get_flat_actor_params().dtype)
        label += f", curvature_dtype=auto -> {chosen.removeprefix('torch.')}"
    elif curvature_dtype:
        label += f", curvature_dtype={curvature_dtype}"
    if adapted_params != "all":
        label += f", adapted_params={adapted_params}" + (f" ({context_size})" if context_size else "")
    print(
        f"{case:5s} [{label}] device={model.device} threads={threads} malloc_tuning={tuned} "
        f"iterations={iterations} "
        f"(+1 warm-up, {warm:.2f} s) "
        f"transitions/iter={vec_steps * env.num_envs}\n"
        f"      wall s/iter={seconds:.2f}  sample={split['sample']:.2f}  inner={split['inner']:.2f}  "
        f"outer={split['outer']:.2f}  bare_env={bare:.2f}  ratio={seconds / bare:.1f}  "
        f"sampling_ratio={split['sample'] / bare:.2f}  peak_rss={rss:.0f} MB\n"
        f"      sample = env {env_s:.2f} + collect {collect_s:.2f} + process {process_s:.2f}  "
        f"(env+collect)/bare={(env_s + collect_s) / bare:.2f}\n"
        f"      process CPU s/iter={cpu:.2f}  bare_env CPU={cpu_bare:.2f}  CPU ratio={cpu / cpu_bare:.1f}  "
        f"line-search steps per iteration: {line_search}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--case", choices=["point", "carml"], help="run one case in this process")
    parser.add_argument("--iterations", type=int, default=2, help="timed meta-iterations per case")
    parser.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "1")))
    parser.add_argument(
        "--cg-subsample", type=float, help="run only this cg_subsample (default: 1.0 and 0.2)"
    )
    parser.add_argument(
        "--curvature-dtype", help="run only this curvature_dtype (default: float32, bfloat16 and auto)"
    )
    parser.add_argument(
        "--no-malloc-tuning",
        action="store_true",
        help="leave glibc's thresholds (see sb3_maml.common.memory)",
    )
    parser.add_argument(
        "--adapted-params", default="all", help="what the inner step adapts: all (MAML), head (ANIL), context"
    )
    parser.add_argument(
        "--context-size", type=int, default=0, help="CAVIA's context size (--adapted-params context)"
    )
    parser.add_argument(
        "--device", default="cpu", help="the policy's device (cuda: envs on the CPU, the rest on the GPU)"
    )
    args = parser.parse_args()
    dtype = None if args.curvature_dtype in (None, "float32") else args.curvature_dtype
    if args.case and args.cg_subsample is not None and args.curvature_dtype is not None:
        run_case(
            args.case,
            args.iterations,
            args.threads,
            not args.no_malloc_tuning,
            args.cg_subsample,
            dtype,
            args.device,
            args.adapted_params,
            args.context_size,
        )
        return
    cases = [args.case] if args.case else ["point", "carml"]
    fractions = [args.cg_subsample] if args.cg_subsample is not None else [1.0, 0.2]
    dtypes = [args.curvature_dtype] if args.curvature_dtype is not None else ["float32", "bfloat16", "auto"]
    for case in cases:
        for fraction in fractions:
            for name in dtypes:
                cmd = [sys.executable, __file__, "--case", case, "--iterations", str(args.iterations)]
                cmd += [
                    "--threads",
                    str(args.threads),
                    "--cg-subsample",
                    str(fraction),
                    "--curvature-dtype",
                    name,
                ]
                cmd += ["--no-malloc-tuning"] if args.no_malloc_tuning else []
                cmd += ["--device", args.device, "--adapted-params", args.adapted_params]
                cmd += ["--context-size", str(args.context_size)]
                subprocess.run(cmd, check=True, cwd=ROOT)


if __name__ == "__main__":
    main()
