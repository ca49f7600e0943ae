"""Fault injection: a SIGKILL inside a checkpoint save, an env that raises mid-rollout, a full disk during a
save. (NaN rewards and observations: test_maml_nonfinite.py.) Each leaves every checkpoint loadable and the
model as it was."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch as th
from stable_baselines3.common.vec_env import VecEnvWrapper

from carml_tools.log_rows import capture_logs
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML

TESTS = Path(__file__).resolve().parent
TINY = dict(meta_batch_size=2, fast_batch_size=2, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))

TRAIN_UNTIL_KILLED = """
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[2])
import stable_baselines3.common.base_class as base_class
from meta_rl_envs.navigation import Navigation2DVecEnv
from stable_baselines3.common.callbacks import CheckpointCallback
from sb3_maml import MAML

real_save, saves = base_class.save_to_zip_file, []

def save_then_hang_in_the_fifth(save_path, *args, **kwargs):
    saves.append(1)
    if len(saves) < 5:
        return real_save(save_path, *args, **kwargs)
    save_path.write(b"the first bytes of a checkpoint")  # killed in the middle of this save
    save_path.flush()
    Path(sys.argv[1], "inside_save").touch()
    time.sleep(120)

base_class.save_to_zip_file = save_then_hang_in_the_fifth
model = MAML("MlpPolicy", Navigation2DVecEnv(4), meta_batch_size=2, fast_batch_size=2, seed=0,
             policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))
model.learn(10**9, callback=CheckpointCallback(save_freq=7, save_path=sys.argv[1], name_prefix="ckpt"))
"""


@pytest.mark.slow
def test_sigkill_inside_a_save_leaves_every_checkpoint_loadable(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(TESTS.parent), "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-c", TRAIN_UNTIL_KILLED, str(tmp_path), str(TESTS)], env=env)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "inside_save").exists() and time.monotonic() < deadline:
            assert process.poll() is None, "the training process ended before its fifth save"
            time.sleep(0.05)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert (tmp_path / "inside_save").exists()
    zips = sorted(tmp_path.glob("ckpt_*.zip"))
    assert len(zips) == 4  # the fifth never replaced anything: saves are atomic
    for path in zips:
        MAML.load(path, env=Navigation2DVecEnv(4))
    (partial,) = tmp_path.glob(".ckpt_*.tmp")  # what the killed save left, hidden
    target = tmp_path / partial.name[1:].split(f".{process.pid}.")[0]
    MAML.load(zips[-1], env=Navigation2DVecEnv(4)).save(target)  # the next save of that target cleans up
    assert not partial.exists() and target.is_file()


class RaisesAt(VecEnvWrapper):
    """Raises from ``step_wait`` at its ``at``-th step: a simulator crashing mid-rollout."""

    def __init__(self, venv, at: int) -> None:
        super().__init__(venv)
        self.at, self.steps = at, 0

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        self.steps += 1
        if self.steps == self.at:
            raise RuntimeError("simulator crashed")
        return self.venv.step_wait()


def test_an_env_raising_mid_rollout_leaves_the_model_intact_and_trainable():
    model = MAML("MlpPolicy", RaisesAt(Navigation2DVecEnv(4), at=150), seed=0, **TINY)
    rows = capture_logs(model)
    params = model.policy.get_flat_actor_params()
    with pytest.raises(RuntimeError, match="simulator crashed"):
        model.learn(n_meta_iterations=1)  # in the validation sampling, after the inner step
    assert th.equal(model.policy.get_flat_actor_params(), params) and rows.rows == []  # no step taken
    model.set_env(Navigation2DVecEnv(4))
    model.learn(n_meta_iterations=1)
    assert not th.equal(model.policy.get_flat_actor_params(), params)


def test_a_full_disk_during_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    import stable_baselines3.common.base_class as base_class

    model = MAML("MlpPolicy", Navigation2DVecEnv(4), seed=0, **TINY)
    model.save(tmp_path / "maml")  # SB3's naming: .zip appended
    before = (tmp_path / "maml.zip").read_bytes()

    def fail_midway(save_path, *args, **kwargs):
        save_path.write(b"half a checkpoint")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(base_class, "save_to_zip_file", fail_midway)
    model.policy.log_std.data += 1.0
    with pytest.raises(OSError, match="No space left"):
        model.save(tmp_path / "maml.zip")
    assert (tmp_path / "maml.zip").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maml.zip"]  # no temporary left behind
    monkeypatch.undo()
    model.save(tmp_path / "maml.zip")
    assert th.equal(MAML.load(tmp_path / "maml.zip").policy.log_std, model.policy.log_std)
