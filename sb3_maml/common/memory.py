"""Keep freed memory in the process heap, so that large tensor temporaries do not page-fault.

Torch allocates CPU tensors with the C library's malloc. glibc serves blocks above its mmap threshold
(128 KiB, adapting up to 32 MiB) with fresh mappings and unmaps them on free, and trims the heap top
back to the OS; a meta-iteration allocates thousands of 16-64 MB temporaries (activations of 20 tasks
x 6000 steps), each then zero-filled page by page on first touch. Measured on the 2-D point benchmark:
~75,000 minor page faults per KL-Hessian-vector product and 22% more CPU time than with the thresholds
raised. This is process-wide, so it is opt-in: ``python -m carml_tools.train`` and the benchmarks call it.

A kept heap can grow by fragmentation from one meta-iteration to the next; ``release_freed_memory``
(``malloc_trim``) hands the free pages back, holes included, and the ``ReleaseFreedMemory`` callback does it
once per meta-iteration, for the runs that keep the heap (measured in docs/misc/benchmarks.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

from stable_baselines3.common.callbacks import BaseCallback

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 1 << 30  # 1 GiB: larger requests still get their own mapping
_TRIM_THRESHOLD = 1 << 31  # return heap memory to the OS only above 2 GiB of free space


@functools.cache
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


def release_freed_memory() -> bool:
    """Return the heap's free pages to the OS (glibc ``malloc_trim(0)``); False where unavailable."""
    trim = getattr(_libc(), "malloc_trim", None)
    return bool(trim(0)) if trim is not None else False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; False where glibc is not the libc."""
    mallopt = getattr(_libc(), "mallopt", None)
    if mallopt is None:
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD)
    )


class ReleaseFreedMemory(BaseCallback):
    """Release the heap's free pages at the start of every meta-iteration (``on_rollout_start``), when the
    previous iteration's batches and curvature data are freed: the companion of ``keep_freed_memory``."""

    def _on_rollout_start(self) -> None:
        release_freed_memory()

    def _on_step(self) -> bool:
        return True
