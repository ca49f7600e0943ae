"""Fault injection: a SIGKILL while checkpointing, an env that raises mid-rollout, a full disk during a
save. (NaN rewards and observations: test_maml_nonfinite.py.) Each leaves every checkpoint loadable and the
model as it was."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from point_env import PointNavVecEnv
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_maml import MAML

TESTS = Path(__file__).resolve().parent
TINY = dict(meta_batch_size=2, fast_batch_size=2, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))

TRAIN_FOREVER = """
import sys
sys.path.insert(0, sys.argv[2])
from point_env import PointNavVecEnv
from stable_baselines3.common.callbacks import CheckpointCallback
from sb3_maml import MAML
model = MAML("MlpPolicy", PointNavVecEnv(4), meta_batch_size=2, fast_batch_size=2, seed=0,
             policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))
model.learn(10**9, callback=CheckpointCallback(save_freq=7, save_path=sys.argv[1], name_prefix="ckpt"))
"""


def test_sigkill_while_checkpointing_leaves_every_checkpoint_loadable(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(TESTS.parent), "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-c", TRAIN_FOREVER, str(tmp_path), str(TESTS)], env=env)
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("ckpt_*.zip"))) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(np.random.default_rng().uniform(0, 0.2))  # somewhere inside a save, or not
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    zips = sorted(tmp_path.glob("ckpt_*.zip"))
    assert len(zips) >= 5
    for path in zips:  # the saves are atomic: a killed one never replaced or left a partial zip
        MAML.load(path, env=PointNavVecEnv(4))
    # A killed save can leave only a hidden temporary, which the next save of that name removes.
    assert all(
        p.name.startswith(".") and p.suffix == ".tmp" for p in tmp_path.iterdir() if p.suffix != ".zip"
    )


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
    model = MAML("MlpPolicy", RaisesAt(PointNavVecEnv(4), at=150), seed=0, **TINY)
    params, timesteps = model.policy.get_flat_actor_params(), model.num_timesteps
    with pytest.raises(RuntimeError, match="simulator crashed"):
        model.learn(n_meta_iterations=1)  # in the validation sampling, after the inner step
    assert th.equal(model.policy.get_flat_actor_params(), params) and model._n_updates == 0
    assert model.num_timesteps >= timesteps
    model.set_env(PointNavVecEnv(4))
    model.learn(n_meta_iterations=1)
    assert not th.equal(model.policy.get_flat_actor_params(), params)


def test_a_full_disk_during_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    import stable_baselines3.common.base_class as base_class

    model = MAML("MlpPolicy", PointNavVecEnv(4), seed=0, **TINY)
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
