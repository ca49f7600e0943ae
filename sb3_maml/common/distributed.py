"""Data-parallel meta-iterations on torch.distributed: which tasks a rank owns, and the reductions.

A meta-batch's tasks are split into contiguous, balanced blocks, one per rank (rank r owns tasks
``task_slice(M)``); each rank samples, adapts and differentiates its own tasks, and every quantity the
TRPO step reads (the meta-gradient, each KL-Hessian-vector product of the conjugate gradient, the line
search's surrogate and KL, the count of tasks with data) is a sum over tasks. ``task_sum`` gathers every
rank's per-task terms and adds them one task at a time in task order, so every rank takes the same step
and the sum is the same arithmetic at any world size: a seeded run is bit-identical on 1 or N ranks
(float addition is not associative, so an all-reduce of per-rank partial sums would not be, and the
conjugate gradient on a nearly singular KL Hessian amplifies that last-bit difference to 1e-2 in the
parameters within a few meta-iterations). A script started
by ``torchrun`` runs this way without change: ``from_environment`` initializes the default process group
from torchrun's variables (``WORLD_SIZE``, ``RANK``, ``MASTER_ADDR``, ``MASTER_PORT``) when the script
has not; gloo on CPU, NCCL when the policy is on a GPU. A group made here is destroyed at exit, while
the interpreter is still whole: left to interpreter teardown, gloo's worker threads can abort the
process (``terminate called without an active exception``, SIGABRT) after a run that succeeded.

A rank that fails closes its connections, so the others' next collective raises (gloo reports the
closed peer) instead of waiting; ``PROCESS_GROUP_TIMEOUT`` bounds any other wait.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
import torch.distributed as dist

# How long a collective may wait for a rank that is alive but silent before every rank raises.
PROCESS_GROUP_TIMEOUT = datetime.timedelta(minutes=10)


@dataclass(frozen=True)
class Ranks:
    """This process's place among ``world_size`` data-parallel ranks (one rank: every reduction is the
    identity and no process group is needed). ``device``: where collectives' tensors live (NCCL needs
    the GPU)."""

    rank: int = 0
    world_size: int = 1
    device: th.device = field(default_factory=lambda: th.device("cpu"))

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that logs, saves and runs the callbacks."""
        return self.rank == 0

    def task_slice(self, n_tasks: int) -> slice:
        """This rank's block of a meta-batch of ``n_tasks``: contiguous, sizes differing by at most one
        (the first ``n_tasks % world_size`` ranks take one more)."""
        if n_tasks < self.world_size:
            raise ValueError(
                f"meta_batch_size ({n_tasks}) must be at least the number of ranks ({self.world_size}): "
                "every rank needs a task"
            )
        size, extra = divmod(n_tasks, self.world_size)
        start = self.rank * size + min(self.rank, extra)
        return slice(start, start + size + (self.rank < extra))

    def sum(self, tensor: th.Tensor) -> th.Tensor:
        """The sum of ``tensor`` over ranks (a new tensor, same device and dtype as given)."""
        if self.world_size == 1:
            return tensor
        out = tensor.detach().to(self.device, copy=True)
        with _peer_failures():
            dist.all_reduce(out, op=dist.ReduceOp.SUM)
        return out.to(tensor.device)

    def task_sum(self, rows: th.Tensor) -> th.Tensor:
        """The sum over every rank's tasks of per-task terms ``rows`` [n_r, ...] (this rank's tasks, in
        order), added one task at a time in task order after gathering them: the same additions in the
        same order at any world size, on every rank."""
        every = self.gather_rows(rows)
        if len(every) == 0:
            raise ValueError("task_sum needs at least one task")
        total = every[0].clone()
        for row in every[1:]:
            total += row
        return total

    def sums(self, values: Sequence[float | th.Tensor]) -> np.ndarray:
        """Sums over ranks of a few numbers (or one-element tensors), in float64, in one reduction: for counts
        (exact at any world size) and logged statistics; a sum that training reads goes through
        ``task_sum``."""
        local = th.tensor([float(v) for v in values], dtype=th.float64)
        return self.sum(local).numpy()

    def maxima(self, values: Sequence[int]) -> list[int]:
        """The largest of every rank's value, for each of a few integers, in one reduction."""
        if self.world_size == 1:
            return [int(v) for v in values]
        out = th.tensor([int(v) for v in values], dtype=th.int64, device=self.device)
        with _peer_failures():
            dist.all_reduce(out, op=dist.ReduceOp.MAX)
        return [int(v) for v in out.tolist()]

    def gather_rows(self, tensor: th.Tensor) -> th.Tensor:
        """Every rank's ``tensor`` [n_r, ...] concatenated along dim 0 in rank order (n_r may differ)."""
        if self.world_size == 1:
            return tensor
        rows = self.sum(
            th.nn.functional.one_hot(th.tensor(self.rank), self.world_size).to(th.float64) * len(tensor)
        )
        counts = [int(c) for c in rows.tolist()]
        padded = th.zeros((max(counts), *tensor.shape[1:]), dtype=tensor.dtype, device=self.device)
        padded[: len(tensor)] = tensor.to(self.device)
        parts = [th.empty_like(padded) for _ in range(self.world_size)]
        with _peer_failures():
            dist.all_gather(parts, padded)
        return th.cat([p[:c] for p, c in zip(parts, counts, strict=True)]).to(tensor.device)

    def broadcast(self, tensor: th.Tensor) -> th.Tensor:
        """Rank 0's ``tensor`` on every rank."""
        if self.world_size == 1:
            return tensor
        out = tensor.detach().to(self.device, copy=True).contiguous()
        with _peer_failures():
            dist.broadcast(out, src=0)
        return out.to(tensor.device)

    def broadcast_object(self, obj: Any) -> Any:
        """Rank 0's picklable ``obj`` on every rank."""
        if self.world_size == 1:
            return obj
        box = [obj]
        with _peer_failures():
            dist.broadcast_object_list(box, src=0, device=self.device if self.device.type == "cuda" else None)
        return box[0]


@contextlib.contextmanager
def _peer_failures() -> Iterator[None]:
    """A collective that fails because another rank died or timed out raises an error saying so."""
    try:
        yield
    except RuntimeError as error:  # gloo's closed or reset connection, NCCL's abort, a timeout
        raise RuntimeError(
            f"a collective with the other data-parallel ranks failed, most likely because one of "
            f"them crashed or stalled (see its log): {error}"
        ) from error


def _destroy_process_group() -> None:
    """Destroy the default process group if it still exists (a script may have destroyed it)."""
    if dist.is_initialized():
        dist.destroy_process_group()


def launched_by_torchrun() -> bool:
    """Whether torchrun's variables name more than one process."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def from_environment(device: th.device) -> Ranks:
    """This process's ``Ranks``: from the default process group if the script made one, else from
    torchrun's environment (the group is then initialized here: NCCL for a GPU ``device``, gloo
    otherwise), else a single rank."""
    device = th.device(device)
    if not dist.is_available():
        if launched_by_torchrun():
            raise RuntimeError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
        return Ranks(device=device)
    if not dist.is_initialized():
        if not launched_by_torchrun():
            return Ranks(device=device)
        for name in ("RANK", "MASTER_ADDR", "MASTER_PORT"):
            if name not in os.environ:
                raise ValueError(f"WORLD_SIZE > 1 but {name} is not set: launch with torchrun")
        backend = "nccl" if device.type == "cuda" else "gloo"
        if backend == "nccl" and device.index is None:
            device = th.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            th.cuda.set_device(device)
        dist.init_process_group(backend=backend, timeout=PROCESS_GROUP_TIMEOUT)
        atexit.register(_destroy_process_group)
    backend = dist.get_backend()
    if backend == "nccl" and device.type != "cuda":
        raise ValueError("the process group uses NCCL, which needs the policy on a GPU (device='cuda')")
    collective_device = device if backend == "nccl" else th.device("cpu")
    return Ranks(dist.get_rank(), dist.get_world_size(), collective_device)
