"""The tolerances of the comparisons with stored data hold on another matmul path: every ``stored_data`` test
reruns in a fresh process with MKL's conditional numerical reproducibility set to its plain SSE2 code path
(``MKL_CBWR=COMPATIBLE``, what an old or unknown CPU gets) and two threads, which round float32 matmuls
differently from this machine's default kernels (checked first, so the rerun proves something)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th

pytestmark = pytest.mark.slow  # subprocesses, rl_zoo3 runs or stored-data reruns

ROOT = Path(__file__).resolve().parents[1]
OTHER_PATH = {"MKL_CBWR": "COMPATIBLE", "OMP_NUM_THREADS": "2"}
EXTRAS = ("mujoco", "metaworld")  # the optional extras whose tests skip without them
PROBE = """
import sys, numpy as np, torch as th
from sb3_maml import MAML
from meta_rl_envs.navigation import Navigation2DVecEnv
model = MAML.load("tests/data/maml_release_2aa7cd6.zip", env=Navigation2DVecEnv(4))
obs = np.random.default_rng(0).normal(size=(256, 2)).astype(np.float32)
np.save(sys.argv[1], model.predict(obs, deterministic=True)[0])
"""


def _probe(out: Path, **env: str) -> np.ndarray:
    """The release zip's actions on 256 observations, computed in a fresh process with ``env``."""
    full = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    full.update(PYTHONPATH=str(ROOT), **env)
    subprocess.run([sys.executable, "-c", PROBE, str(out)], cwd=ROOT, env=full, check=True, timeout=120)
    return np.load(out)


@pytest.mark.skipif(not th.backends.mkl.is_available(), reason="this torch build does not use MKL")
def test_stored_data_comparisons_hold_on_another_matmul_path(tmp_path):
    default = _probe(tmp_path / "default.npy")
    other = _probe(tmp_path / "other.npy", **OTHER_PATH)
    assert not np.array_equal(default, other), "MKL_CBWR=COMPATIBLE rounds like the default here"
    env = {**os.environ, **OTHER_PATH}
    command = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-m", "stored_data", "tests", "-rs"]
    command += ["--basetemp", str(tmp_path / "basetemp")]
    out = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-4000:]
    summary = out.stdout.strip().splitlines()[-1]
    assert "failed" not in summary and " passed" in summary, summary
    # A skip is allowed only for an optional extra this install lacks (the mujoco and metaworld extras).
    missing = [name for name in EXTRAS if importlib.util.find_spec(name) is None]
    skips = [line for line in out.stdout.splitlines() if line.startswith("SKIPPED")]
    assert [line for line in skips if not any(f"the {name} extra" in line for name in missing)] == [], summary
