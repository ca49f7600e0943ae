"""Running a worker command line on N ranks as a user would launch it (torchrun on a free port), for the
benchmarks that compare world sizes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_ranks(world: int, script: list[str]) -> dict:
    """Run a worker command line ``script`` on ``world`` ranks, one torch thread each (torchrun on a free
    port when more than one, as a user would launch it); the JSON of rank 0's ``RESULT`` line."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    command = [sys.executable, *script]
    if world > 1:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        launcher = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={world}"]
        command = [*launcher, f"--master_port={port}", *script]
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout
    line = next(x for x in out.splitlines() if x.startswith("RESULT "))
    return json.loads(line.removeprefix("RESULT "))
