"""A run split across sittings equals a straight one: ``--save-freq`` checkpoints fall between
meta-iterations, and ``carml_tools.zoo train --resume CKPT`` (``make reproduce RESUME=CKPT``) continues the
checkpoint's run, with its own generators, to the recipe's iteration budget."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest
import torch as th

from carml_tools import zoo
from sb3_maml import MAML, ProMP

pytestmark = pytest.mark.slow  # subprocesses, rl_zoo3 runs or stored-data reruns

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
# 2 tasks x 2 episodes in 4 slots: 100 vectorized steps a phase, 200 a meta-iteration of 800 transitions.
TINY = [
    "--hyperparams", "meta_batch_size:2", "fast_batch_size:2", "n_envs:4",
    "callback:[{'sb3_maml.common.callbacks.StopAfterMetaIterations':{'max_meta_iterations':4}}]",
]  # fmt: skip


# torchrun's launcher on this machine, as make reproduce RANKS=2 runs it.
TWO_RANKS = ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]


def train(
    cwd: Path, exp: str, *extra: str, launcher: Sequence[str] = (), tiny: Sequence[str] = TINY
) -> subprocess.CompletedProcess:
    algo = exp.split("_")[0]
    command = [
        sys.executable, *launcher, "-m", "carml_tools.zoo", "train", "--algo", algo,
        "--env", "Navigation2D-v0", "--gym-packages", "meta_rl_envs",
        "--conf-file", str(ROOT / "zoo_hparams" / f"{exp}.yml"),
        "-f", "logs", "-tb", "runs", "--seed", "3", "--eval-freq", "-1", "--num-threads", "1", *tiny, *extra,
    ]  # fmt: skip
    return subprocess.run(command, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("exp", ["maml_navigation2d", "promp_navigation2d"])
def test_a_run_continued_from_a_checkpoint_equals_the_straight_run(tmp_path, exp):
    algo, cls = exp.split("_")[0], {"maml_navigation2d": MAML, "promp_navigation2d": ProMP}[exp]
    # --save-freq 1200: due each time the run's transitions (at most 800 a meta-iteration; a goal reached
    # ends an episode) cross a multiple of 1200, written when the next iteration starts, named by the count.
    out = train(tmp_path, exp, "--save-freq", "1200")
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    run = tmp_path / "logs" / algo / "Navigation2D-v0_1"
    checkpoints = sorted(run.glob("rl_model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[2]))
    saved = [cls.load(p, device="cpu") for p in checkpoints]
    assert [int(p.stem.split("_")[2]) for p in checkpoints] == [m.num_timesteps for m in saved]
    assert saved[0].meta_iterations_this_run == 2 and 1200 <= saved[0].num_timesteps <= 1600
    crossed = [m.num_timesteps // 1200 for m in saved]
    assert crossed == sorted(set(crossed)) and len(saved) >= 2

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


def _policy(path: Path) -> dict[str, th.Tensor]:
    model = MAML.load(path, device="cpu")
    return {"num_timesteps": th.tensor(model.num_timesteps), **model.policy.state_dict()}


def _assert_same(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert th.equal(a[name], b[name]), name


def test_a_run_on_two_ranks_equals_one_rank_and_resumes_at_any_world_size(tmp_path):
    # One task per round on both layouts (n_envs = fast_batch_size), so each rank does one rank's
    # arithmetic: 800 transitions a meta-iteration (no goal is reached in these 4 at seed 3, measured), so
    # --save-freq 1600 writes a checkpoint after 2 and 4 (as the 5th starts, before the budget stops it).
    tiny = [*(x.replace("n_envs:4", "n_envs:2") for x in TINY), "--save-freq", "1600"]
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir(), two.mkdir()
    for cwd, launcher in ((one, ()), (two, TWO_RANKS)):
        out = train(cwd, "maml_navigation2d", launcher=launcher, tiny=tiny)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    runs = {cwd: cwd / "logs" / "maml" / "Navigation2D-v0_1" for cwd in (one, two)}
    # Rank 0 alone wrote: one run folder, one TensorBoard run, the checkpoint where one rank writes it.
    assert [p.name for p in (two / "logs" / "maml").iterdir()] == ["Navigation2D-v0_1"]
    assert len(list((two / "runs").rglob("events.out.tfevents.*"))) == 1
    for run in runs.values():
        assert sorted(p.name for p in run.glob("rl_model_*")) == [
            f"rl_model_{n}_steps.zip" for n in (1600, 3200)
        ]
    straight = _policy(runs[one] / "Navigation2D-v0.zip")
    _assert_same(_policy(runs[two] / "Navigation2D-v0.zip"), straight)  # world-size invariance via rl_zoo3
    # Continued on 2 ranks from either world size's checkpoint, and on 1 rank from the 2-rank one.
    for cwd, launcher, checkpoint in ((one, TWO_RANKS, one), (two, TWO_RANKS, two), (two, (), two)):
        resume = ["--resume", str(runs[checkpoint] / "rl_model_1600_steps.zip")]
        out = train(cwd, "maml_navigation2d", *resume, launcher=launcher, tiny=tiny)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    for run in ("Navigation2D-v0_2", "Navigation2D-v0_3"):
        for cwd in (one, two) if run.endswith("_2") else (two,):
            _assert_same(_policy(cwd / "logs" / "maml" / run / "Navigation2D-v0.zip"), straight)


def test_other_ranks_write_nowhere_and_optimize_is_refused_under_torchrun(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    maml = ["--algo", "maml"]
    assert zoo._rank_zero_writes_the_run([*maml, "-f", "logs"]) == [*maml, "-f", "logs"]
    with pytest.raises(ValueError, match="-optimize runs one process per trial"):
        zoo._rank_zero_writes_the_run([*maml, "-optimize"])
    with pytest.raises(ValueError, match="--algo ppo would train 2 independent copies"):
        zoo._rank_zero_writes_the_run(["--algo", "ppo"])
    monkeypatch.setenv("RANK", "1")
    args = zoo._rank_zero_writes_the_run([*maml, "-f", "logs", "-tb", "runs"])
    assert args[:6] == [*maml, "-f", "logs", "-tb", "runs"] and args[8:] == ["--tensorboard-log", ""]
    assert args[6] == "--log-folder" and Path(args[7]).is_dir() and "logs" not in args[7]


def test_make_reproduce_runs_torchrun_for_ranks_and_refuses_what_it_cannot():
    def make(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["make", "-n", "reproduce", *args], cwd=ROOT, capture_output=True, text=True)

    dry = make("EXP=maml_halfcheetah_vel", "RANKS=2").stdout
    assert "-m torch.distributed.run --standalone --nproc_per_node=2 -m carml_tools.zoo train" in dry
    assert "torch.distributed" not in make("EXP=maml_halfcheetah_vel").stdout
    for args, message in (
        (["EXP=ppo", "RANKS=2"], "only the meta-algorithms (maml promp pretrained) train data-parallel"),
        (["EXP=maml", "RANKS=two"], "RANKS must be a number of processes"),
    ):
        out = subprocess.run(["make", "check-exp", *args], cwd=ROOT, capture_output=True, text=True)
        assert out.returncode != 0 and message in out.stdout + out.stderr, args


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
