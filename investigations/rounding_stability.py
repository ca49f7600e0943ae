"""How far a shipped agent's deterministic rows move on another float rounding path.

Usage: ``python investigations/rounding_stability.py MODEL.zip [MODEL.zip ...] [--n-tasks 100]``. Each model's
unadapted, deterministic evaluation (``carml_tools.evaluate``, adaptation step 0 for meta-learners) runs
twice in fresh processes: on MKL's default kernels and with ``MKL_CBWR=COMPATIBLE`` (plain SSE2, what an old
or unknown CPU gets), which round float32 matmuls differently. Per model it prints the success rate on
each path, how many layouts changed outcome and how many returns moved by more than 1 %: an agent whose
closed loop amplifies a last-place rounding difference is one whose documented per-layout outcomes will
not regenerate on another CPU (``ROUNDING_CHAOTIC`` in ``tests/test_shipped_results.py``).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from sb3_maml.common.evaluation import OUTCOMES

ROOT = Path(__file__).resolve().parents[1]
PATHS = {"default": {}, "compatible": {"MKL_CBWR": "COMPATIBLE"}}
RETURN_RTOL = 1e-2  # tests/test_shipped_results.py's tolerance


def per_layout(model: str, n_tasks: int, out: Path, extra_env: dict[str, str]) -> list[dict[str, str]]:
    """The model's deterministic per-layout outcomes on the first ``n_tasks`` held-out tasks."""
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    env.update(PYTHONPATH=str(ROOT), **extra_env)
    command = [sys.executable, "-m", "carml_tools.evaluate", model, "--n-tasks", str(n_tasks)]
    command += ["--num-steps", "0", "--out", str(out)]
    subprocess.run(command, cwd=ROOT, env=env, check=True, capture_output=True)
    with out.with_name(out.name + "_tasks.csv").open() as f:
        return [r for r in csv.DictReader(f) if r["n_draws"] == "1"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+")
    parser.add_argument("--n-tasks", type=int, default=100)
    args = parser.parse_args()
    if args.n_tasks < 1:
        raise ValueError(f"--n-tasks must be >= 1, got {args.n_tasks}")
    print("model | success % default / compatible | layouts with another outcome | returns moved > 1 %")
    with tempfile.TemporaryDirectory() as tmp:
        for model in args.models:
            a, b = (per_layout(model, args.n_tasks, Path(tmp) / name, env) for name, env in PATHS.items())
            pairs = list(zip(a, b, strict=True))
            flips = sum(any(x[o] != y[o] for o in OUTCOMES) for x, y in pairs)
            returns = [(float(x["mean_return"]), float(y["mean_return"])) for x, y in pairs]
            moved = sum(abs(x - y) > RETURN_RTOL * abs(x) for x, y in returns)
            rates = [100 * sum(int(r["success"]) for r in rows) / len(rows) for rows in (a, b)]
            print(f"{model} | {rates[0]:.1f} / {rates[1]:.1f} | {flips} of {len(a)} | {moved} of {len(a)}")


if __name__ == "__main__":
    main()
