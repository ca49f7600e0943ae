"""A run split across sittings equals a straight one: ``--save-freq`` checkpoints fall between
meta-iterations, and ``carml_tools.zoo train --resume CKPT`` (``make reproduce RESUME=CKPT``) continues the
checkpoint's run, with its own generators, to the recipe's iteration budget."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

from sb3_maml import MAML, ProMP

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
# 2 tasks x 2 episodes in 4 slots: 100 vectorized steps a phase, 200 a meta-iteration of 800 transitions.
TINY = [
    "--hyperparams", "meta_batch_size:2", "fast_batch_size:2", "n_envs:4",
    "callback:[{'sb3_maml.callbacks.StopAfterMetaIterations':{'max_meta_iterations':4}}]",
]  # fmt: skip


def train(cwd: Path, exp: str, *extra: str) -> subprocess.CompletedProcess:
    algo = exp.split("_")[0]
    command = [
        sys.executable, "-m", "carml_tools.zoo", "train", "--algo", algo, "--env", "Navigation2D-v0",
        "--gym-packages", "sb3_maml.envs", "--conf-file", str(ROOT / "zoo_hparams" / f"{exp}.yml"),
        "-f", "logs", "-tb", "runs", "--seed", "3", "--eval-freq", "-1", "--num-threads", "1", *TINY, *extra,
    ]  # fmt: skip
    return subprocess.run(command, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("exp", ["maml_navigation2d", "promp_navigation2d"])
def test_a_run_continued_from_a_checkpoint_equals_the_straight_run(tmp_path, exp):
    algo, cls = exp.split("_")[0], {"maml_navigation2d": MAML, "promp_navigation2d": ProMP}[exp]
    # --save-freq 1200 over 4 envs: due every 300 vectorized steps, in the 2nd and at the last step of the
    # 3rd meta-iteration; each is written when the next iteration starts, after 2 and 3 of the 4.
    out = train(tmp_path, exp, "--save-freq", "1200")
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    run = tmp_path / "logs" / algo / "Navigation2D-v0_1"
    checkpoints = sorted(run.glob("rl_model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[2]))
    assert [cls.load(p, device="cpu").meta_iterations_this_run for p in checkpoints] == [2, 3]

    out = train(tmp_path, exp, "--resume", str(checkpoints[0]))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    straight = cls.load(run / "Navigation2D-v0.zip", device="cpu")
    continued = cls.load(tmp_path / "logs" / algo / "Navigation2D-v0_2" / "Navigation2D-v0.zip", device="cpu")
    assert (continued.num_timesteps, continued.meta_iterations_this_run) == (straight.num_timesteps, 4)
    assert straight.meta_iterations_this_run == 4
    for (name, a), b in zip(
        straight.policy.state_dict().items(), continued.policy.state_dict().values(), strict=True
    ):
        assert th.equal(a, b), name


def test_resume_refuses_what_it_cannot_continue(tmp_path):
    out = train(tmp_path, "maml_navigation2d", "--resume", "checkpoint")
    assert out.returncode != 0 and "--resume needs a checkpoint zip" in out.stderr
    out = train(tmp_path, "maml_navigation2d", "--resume", "a.zip", "-i", "b.zip")
    assert out.returncode != 0 and "give one" in out.stderr


def test_make_reproduce_passes_resume_in_place_of_the_recipes_init():
    dry = subprocess.run(
        ["make", "-n", "reproduce", "EXP=maml_warm", "RESUME=logs/x/rl_model_8_steps.zip"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    assert "--resume logs/x/rl_model_8_steps.zip" in dry and " -i " not in dry
