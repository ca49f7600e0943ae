"""Data-parallel MAML on torch.distributed (gloo, 2 CPU ranks): identical parameters on every rank,
the same run as one rank (world-size invariance), rank 0 alone writing, and a crashed rank failing the
run instead of hanging it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch.distributed as dist

from sb3_maml.distributed import Ranks

SCRIPT = str(Path(__file__).with_name("distributed_script.py"))
ROOT = str(Path(__file__).resolve().parents[1])

pytestmark = pytest.mark.skipif(not dist.is_available(), reason="this torch build has no torch.distributed")


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    return {**env, "PYTHONPATH": ROOT, "OMP_NUM_THREADS": "1", **extra}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ranks_split_tasks_into_balanced_contiguous_blocks():
    blocks = [Ranks(r, 3).task_slice(8) for r in range(3)]
    assert [(b.start, b.stop) for b in blocks] == [(0, 3), (3, 6), (6, 8)]
    with pytest.raises(ValueError, match="meta_batch_size .2. must be at least the number of ranks .3."):
        Ranks(0, 3).task_slice(2)


def test_two_ranks_under_torchrun_give_one_ranks_run(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir(), two.mkdir()
    # One rank: 4 tasks x 3 episodes in 12 slots. Two ranks: 2 tasks each in 6 slots, launched as a user
    # would, by torchrun; MAML makes the process group itself.
    subprocess.run([sys.executable, SCRIPT, str(one), "12"], check=True, env=_env(), timeout=300)
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port"]
    subprocess.run([*torchrun, str(_free_port()), SCRIPT, str(two), "6"], check=True, env=_env(), timeout=300)
    ref = np.load(one / "rank0.npz")
    rank0, rank1 = np.load(two / "rank0.npz"), np.load(two / "rank1.npz")
    np.testing.assert_array_equal(rank0["params"], rank1["params"])  # the same step on every rank
    np.testing.assert_allclose(rank0["params"], ref["params"], rtol=1e-4, atol=1e-5)
    # Every rank's transitions are counted, so the budget means the same at any world size.
    assert int(rank0["num_timesteps"]) == int(rank1["num_timesteps"]) == int(ref["num_timesteps"])
    # Rank 0 alone writes: one TensorBoard run, one checkpoint.
    assert len(list((two / "tb").iterdir())) == 1
    assert (two / "model.zip").is_file()


def test_a_crashed_rank_fails_the_other_instead_of_hanging(tmp_path):
    port = str(_free_port())
    common = dict(MASTER_ADDR="127.0.0.1", MASTER_PORT=port, WORLD_SIZE="2")
    procs = [
        subprocess.Popen(
            [sys.executable, SCRIPT, str(tmp_path), "6", "--die-at-step", "150"],
            env=_env(RANK=str(rank), LOCAL_RANK=str(rank), **common),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        for rank in range(2)
    ]
    start = time.monotonic()
    outputs = [p.communicate(timeout=120)[0].decode() for p in procs]
    assert procs[1].returncode == 3  # the crash itself
    assert procs[0].returncode not in (0, None), outputs[0][-2000:]
    assert "a collective with the other data-parallel ranks failed" in outputs[0]
    assert time.monotonic() - start < 120
    assert not (tmp_path / "rank0.npz").exists()
