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

from sb3_maml.common.distributed import Ranks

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


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["maml", "promp"])
def test_two_ranks_under_torchrun_give_one_ranks_run(tmp_path, algo):
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir(), two.mkdir()
    # One rank: 4 tasks x 3 episodes in 12 slots. Two ranks: 2 tasks each in 6 slots, launched as a user
    # would, by torchrun; the algorithm makes the process group itself.
    flags = ["--algo", algo]
    subprocess.run([sys.executable, SCRIPT, str(one), "12", *flags], check=True, env=_env(), timeout=300)
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port"]
    port = str(_free_port())
    subprocess.run([*torchrun, port, SCRIPT, str(two), "6", *flags], check=True, env=_env(), timeout=300)
    ref = np.load(one / "rank0.npz")
    rank0, rank1 = np.load(two / "rank0.npz"), np.load(two / "rank1.npz")
    np.testing.assert_array_equal(rank0["params"], rank1["params"])  # the same step on every rank
    # The same arithmetic at any world size (task sums in task order): bit-identical, not just close.
    np.testing.assert_array_equal(rank0["params"], ref["params"])
    # Every rank's transitions are counted, so the budget means the same at any world size.
    assert int(rank0["num_timesteps"]) == int(rank1["num_timesteps"]) == int(ref["num_timesteps"])
    # Rank 0 alone writes: one TensorBoard run, one checkpoint.
    assert len(list((two / "tb").iterdir())) == 1
    assert (two / "model.zip").is_file()
    # The group the algorithm made is destroyed at exit, not left to interpreter teardown (where gloo's
    # threads can abort a finished run).
    assert [(two / f"rank{r}.exit").read_text() for r in range(2)] == ["False", "False"]


@pytest.mark.slow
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


def test_seeded_sampling_gives_each_episode_the_same_randomness_however_the_tasks_are_split():
    """4 tasks x 3 episodes in one call on 12 slots == tasks 0-1 and 2-3 in two calls (two ranks' blocks)
    on 4 slots each (several rounds): episode j's env seed and noise depend on j alone."""
    from meta_rl_envs.navigation import Navigation2DVecEnv
    from sb3_maml import MAML
    from sb3_maml.common.iteration_seeds import IterationSeeds
    from sb3_maml.common.sampler import TaskSampler

    model = MAML("MlpPolicy", Navigation2DVecEnv(12), meta_batch_size=4, fast_batch_size=3, seed=0)
    tasks = model.sample_tasks(4)
    theta = model.policy.get_flat_actor_params()
    seeds = IterationSeeds(seed=5, iteration=2)
    whole = TaskSampler(model.env, model.policy).sample(tasks, theta, 3, seeds=seeds.phase(1, 0, 3))
    small = TaskSampler(Navigation2DVecEnv(4), model.policy)
    halves = [small.sample(tasks[a:b], theta, 3, seeds=seeds.phase(1, a, 3)) for a, b in ((0, 2), (2, 4))]
    np.testing.assert_array_equal(whole.mask, np.concatenate([h.mask for h in halves]))
    for name in ("actions", "obs", "rewards"):  # the policy's matmul on 12 or 4 rows rounds differently
        joined = np.concatenate([getattr(h, name) for h in halves])
        np.testing.assert_allclose(getattr(whole, name), joined, rtol=1e-6, atol=1e-6)
    other_phase = TaskSampler(model.env, model.policy).sample(tasks, theta, 3, seeds=seeds.phase(0, 0, 3))
    assert not np.array_equal(other_phase.actions, whole.actions)
    # The curvature subsets are keyed per task too.
    np.testing.assert_array_equal(
        seeds.curvature_keys(0, range(4), 3)[2:], seeds.curvature_keys(0, range(2, 4), 3)
    )
