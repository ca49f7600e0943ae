"""Keep freed memory in the process heap, so that large tensor temporaries do not page-fault.

Torch allocates CPU tensors with the C library's malloc. glibc serves blocks above its mmap threshold
(128 KiB, adapting up to 32 MiB) with fresh mappings and unmaps them on free, and trims the heap top
back to the OS; a meta-iteration allocates thousands of 16-64 MB temporaries (activations of 20 tasks
x 6000 steps), each then zero-filled page by page on first touch. Measured on the 2-D point benchmark:
~75,000 minor page faults per KL-Hessian-vector product and 22% more CPU time than with the thresholds
raised. This is process-wide, so it is opt-in: ``python -m sb3_maml.train`` and the benchmark call it.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 1 << 30  # 1 GiB: larger requests still get their own mapping
_TRIM_THRESHOLD = 1 << 31  # return heap memory to the OS only above 2 GiB of free space


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; False where glibc is not the libc."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD)
    )
