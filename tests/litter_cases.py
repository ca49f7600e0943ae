"""What leaves files in the system temp dir when nothing redirects it: run by tests/test_no_litter.py in a
fresh pytest process with an empty ``TMPDIR`` (not collected in the suite: its name is not ``test_*``)."""

from __future__ import annotations

import subprocess
import sys

import torch as th
from stable_baselines3.common.utils import configure_logger


def test_an_sb3_logger_without_a_folder():
    configure_logger(verbose=1)  # no tensorboard_log: SB3 makes an SB3-<date> folder


def test_an_optimizer():
    th.optim.Adam([th.zeros(2, requires_grad=True)])  # imports torch._dynamo: torchinductor_<user>


def test_torchrun_and_a_logger_in_its_worker():
    # torchrun makes a torchelastic_* folder; its worker configures a logger without a folder.
    script = "from stable_baselines3.common.utils import configure_logger; configure_logger(verbose=1)"
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=1", "--no-python"]
    subprocess.run([*torchrun, sys.executable, "-c", script], check=True, timeout=120, capture_output=True)
