"""Seconds per meta-iteration of ProMP against MAML-TRPO on the same batches' shape, split into sampling /
inner / outer (the target: ProMP at <= 0.5x MAML-TRPO at CarmlNav's paper scale).

Cases: ``carml``, the CARML paper's scale on CarmlNav-v0 (20 tasks x 20 episodes x up to 300 steps in one
``CarmlNavVecEnv(400)``, 2x100 ReLU, fast_lr 0.05, log_std_init -0.5, maml.yml's env settings) and
``point``, the MAML paper's 2-D navigation (20 x 20 x 100, fast_lr 0.1). Rows: MAML-TRPO exact in
float32 (the paper's products), MAML-TRPO with the curvature levers maml.yml set before 0.5.0
(``cg_subsample=0.2``, bfloat16; it now says ``"auto"``), and ProMP at its defaults (5 Adam epochs). Each
row is its own process, seeded alike, one warm-up iteration, then ``--iterations`` timed ones.
Usage: ``OMP_NUM_THREADS=1 python benchmarks/promp_iteration.py [--case carml|point] [--iterations N]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from carml_tools.log_rows import capture_logs

ROOT = Path(__file__).resolve().parents[1]
ROWS = {
    "maml_exact": ("maml", {"curvature_dtype": None}),
    "maml_levers": ("maml", {"cg_subsample": 0.2, "curvature_dtype": "bfloat16"}),
    "promp": ("promp", {}),
}


def run_row(case: str, row: str, iterations: int) -> None:
    import torch as th
    from torch import nn

    from sb3_maml import MAML, ProMP
    from sb3_maml.common.memory import ReleaseFreedMemory, keep_freed_memory

    th.set_num_threads(1)
    keep_freed_memory()
    if case == "carml":
        import carml_envs

        env = carml_envs.CarmlNavVecEnv(400, normalize_obs=True, relative_goal=True, collision_penalty=100.0)
        policy_kwargs = dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)
        shared = dict(fast_lr=0.05, gae_lambda=0.95)
    else:
        from meta_rl_envs.navigation import Navigation2DVecEnv

        env = Navigation2DVecEnv(400)
        policy_kwargs = dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)
        shared = dict(fast_lr=0.1)
    algo, extra = ROWS[row]
    cls = {"maml": MAML, "promp": ProMP}[algo]
    extra = {**extra, "max_kl": 0.05} if (algo == "maml" and case == "carml") else extra
    model = cls(
        "MlpPolicy", env, seed=0, meta_batch_size=20, fast_batch_size=20, policy_kwargs=policy_kwargs,
        **shared, **extra,
    )  # fmt: skip
    capture = capture_logs(model)
    model.learn(n_meta_iterations=1, callback=ReleaseFreedMemory())  # warm-up: not reported
    start = time.perf_counter()
    model.learn(n_meta_iterations=iterations, reset_num_timesteps=False, callback=ReleaseFreedMemory())
    seconds = (time.perf_counter() - start) / iterations
    rows = capture.rows[1:]
    split = {k: float(np.mean([r[f"time/{k}_s"] for r in rows])) for k in ("sample", "inner", "outer")}
    print(
        f"{case} {row:12s} s/iter={seconds:6.2f}  sample={split['sample']:.2f}  inner={split['inner']:.2f}  "
        f"outer={split['outer']:.2f}  (threads=1, {iterations} iterations after 1 warm-up)",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--case", choices=["carml", "point"], default="carml")
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--row", choices=sorted(ROWS), help="run one row in this process")
    args = parser.parse_args()
    if args.row:
        run_row(args.case, args.row, args.iterations)
        return
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for row in ROWS:
        cmd = [
            sys.executable,
            __file__,
            "--case",
            args.case,
            "--iterations",
            str(args.iterations),
            "--row",
            row,
        ]
        subprocess.run(cmd, check=True, cwd=ROOT, env=env)


if __name__ == "__main__":
    main()
