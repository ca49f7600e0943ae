"""A test run leaves nothing in the system temp dir: conftest.py sends the temporary files of the code under
test (SB3's logger folders, torchrun's and torch's caches, multiprocessing's) to pytest's own directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # subprocesses, rl_zoo3 runs or stored-data reruns

TESTS = Path(__file__).resolve().parent


def _run_litter_cases(tmp_path: Path, *flags: str) -> list[str]:
    """Run tests/litter_cases.py in a fresh pytest with an empty TMPDIR; what it left there."""
    system_tmp = tmp_path / "system_tmp"
    system_tmp.mkdir()
    # Variables an earlier test may have set to a folder in the parent's redirected temp dir (torch sets
    # TORCHINDUCTOR_CACHE_DIR for its subprocesses when it first makes the cache) are dropped.
    env = {k: v for k, v in os.environ.items() if k not in ("SB3_LOGDIR", "TORCHINDUCTOR_CACHE_DIR")}
    env["TMPDIR"] = str(system_tmp)
    command = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *flags]
    command += ["--basetemp", str(tmp_path / "pytest_basetemp"), str(TESTS / "litter_cases.py")]
    out = subprocess.run(command, cwd=TESTS.parent, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "3 passed" in out.stdout
    return sorted(p.name for p in system_tmp.iterdir())


def test_a_test_run_leaves_nothing_in_the_system_temp_dir(tmp_path):
    assert _run_litter_cases(tmp_path) == []


def test_without_the_conftest_the_same_run_litters(tmp_path):
    # The control: the cases do make the litter the suite is kept from leaving.
    left = _run_litter_cases(tmp_path, "--noconftest")
    assert any(name.startswith("SB3-") for name in left), left
    assert any(name.startswith("torchelastic_") for name in left), left
    assert any(name.startswith("torchinductor_") for name in left), left
