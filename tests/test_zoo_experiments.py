"""The six paper experiments end to end at a tiny budget, through the same commands as the full runs.

Each config trains in a subprocess (``python -m rl_zoo3.train`` for TD3, ``python -m carml_tools.zoo train``
for MAML) with only the budget shrunk (n_timesteps, batch sizes, horizon); the saved zips are then loaded
and evaluated on held-out tasks in one fresh ``python -m carml_tools.evaluate`` process, and replayed by
rl_zoo3's ``enjoy``.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from carml_tools.evaluate import main as main_evaluate
from carml_tools.evaluate import saved_env_kwargs

pytestmark = pytest.mark.slow  # subprocesses, rl_zoo3 runs or stored-data reruns

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ("td3_exp1", "td3_exp2", "td3_exp3", "maml_exp1", "maml_exp2", "maml_exp3")
# The recommended recipes of the README's results (the shipped agents were trained with these).
RECIPES = ("td3", "maml", "pretrained", "ppo", "maml_warm")


def recipe_init(exp: str) -> list[str]:
    """rl_zoo3's -i for a recipe that declares the agent it starts from (``recipe: init:``, as make reproduce
    passes it): maml_warm starts from the shipped pretrained agent."""
    with (ROOT / "zoo_hparams" / f"{exp}.yml").open() as f:
        init = (yaml.safe_load(f).get("recipe") or {}).get("init")
    return ["-i", str(ROOT / init)] if init else []


HORIZON = 40
# Shrinks only the budget. MAML's n_timesteps stays large: the YAML's meta-iteration cap, lowered to 2,
# must end the run.
TINY = {
    "td3": ["-n", "150", "--hyperparams", "learning_starts:64", "buffer_size:500", "batch_size:32"],
    "maml": [
        "-n",
        "100000",
        "--hyperparams",
        "meta_batch_size:2",
        "fast_batch_size:2",
        "n_envs:4",
        "callback:[{'sb3_maml.common.callbacks.StopAfterMetaIterations':{'max_meta_iterations':2}}]",
    ],
    "ppo": ["-n", "64", "--hyperparams", "n_envs:4", "n_steps:8", "batch_size:16"],
}
TINY["pretrained"] = TINY["maml"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def yaml_env_kwargs(exp: str) -> dict:
    with (ROOT / "zoo_hparams" / f"{exp}.yml").open() as f:
        return yaml.safe_load(f)["CarmlNav-v0"].get("env_kwargs", {})


def train_command(exp: str) -> list[str]:
    algo = exp.split("_")[0]
    launcher = ["-m", "rl_zoo3.train"] if algo == "td3" else ["-m", "carml_tools.zoo", "train"]
    # --env-kwargs replaces the YAML's env_kwargs in rl_zoo3, so the experiment's own are passed again.
    env_kwargs = {**yaml_env_kwargs(exp), "horizon": HORIZON}
    return [
        sys.executable,
        *launcher,
        "--algo",
        algo,
        "--env",
        "CarmlNav-v0",
        "--gym-packages",
        "carml_envs",
        "--conf-file",
        str(ROOT / "zoo_hparams" / f"{exp}.yml"),
        "-f",
        f"logs/{exp}",
        "-tb",
        f"runs/{exp}",
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "--num-threads",
        "1",
        *TINY[algo],
        *recipe_init(exp),
        "--env-kwargs",
        *[f"{k}:{v!r}" for k, v in env_kwargs.items()],
    ]


def model_zip(root: Path, exp: str) -> Path:
    return root / "logs" / exp / exp.split("_")[0] / "CarmlNav-v0_1" / "CarmlNav-v0.zip"


def train_all(root: Path, experiments: tuple[str, ...]) -> Path:
    """Every experiment trained at the tiny budget in ``root``, two subprocesses at a time."""
    pending = list(experiments)
    while pending:
        batch, pending = pending[:2], pending[2:]
        procs = [
            (
                exp,
                subprocess.Popen(
                    train_command(exp), cwd=root, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
                ),
            )
            for exp in batch
        ]
        for exp, proc in procs:
            out = proc.communicate(timeout=300)[0].decode()
            assert proc.returncode == 0, f"{exp} failed:\n{out[-3000:]}"
    return root


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """All six experiments trained at the tiny budget."""
    return train_all(tmp_path_factory.mktemp("zoo"), EXPERIMENTS)


@pytest.fixture(scope="module")
def recipes(tmp_path_factory) -> Path:
    """The recommended recipes trained at the tiny budget."""
    return train_all(tmp_path_factory.mktemp("recipes"), RECIPES)


@pytest.mark.parametrize("exp", RECIPES)
def test_recommended_recipe_trains_and_loads_with_its_settings(recipes, exp):
    from carml_tools.evaluate import detect_algo, load_model

    zip_path = model_zip(recipes, exp)
    assert saved_env_kwargs(zip_path) == {**yaml_env_kwargs(exp), "horizon": HORIZON}
    algo = detect_algo(zip_path)
    assert algo == {"pretrained": "maml", "maml_warm": "maml"}.get(exp, exp)
    model = load_model(zip_path, algo)
    if exp == "pretrained":
        assert model.num_inner_steps == 0 and model.fast_lr == 0.05
    if exp == "maml_warm":  # the pretrained network (its value head too), now adapted with Meta-SGD
        assert model.num_inner_steps == 1 and model.learn_fast_lr and model.fast_lr == 0.002
        assert model.policy.net_arch == dict(pi=[100, 100], vf=[100, 100])
    dry = subprocess.run(["make", "-n", "reproduce", f"EXP={exp}"], cwd=ROOT, capture_output=True, text=True)
    assert ("-i trained_agents/pretrained/CarmlNav-v0_1/CarmlNav-v0.zip" in dry.stdout) == (
        exp == "maml_warm"
    )


@pytest.mark.parametrize("exp", EXPERIMENTS)
def test_experiment_trains_with_its_settings(trained, exp):
    zip_path = model_zip(trained, exp)
    assert zip_path.is_file()
    assert saved_env_kwargs(zip_path) == {**yaml_env_kwargs(exp), "horizon": HORIZON}
    episodes = np.loadtxt(zip_path.parent / "0.monitor.csv", delimiter=",", skiprows=2, ndmin=2)
    assert len(episodes) > 0 and np.all(episodes[:, 1] <= HORIZON)
    if yaml_env_kwargs(exp)["reward"] == "r2":
        # R2 pays -1 per step and, on the last one, +200 (goal), -100 (collision) or -1 (time-out).
        ret, length = episodes[:, 0], episodes[:, 1]
        last = ret + (length - 1)
        assert np.all(np.isclose(last[:, None], [200.0, -100.0, -1.0]).any(axis=1)), episodes


def test_maml_stops_at_the_meta_iteration_budget(trained):
    from carml_tools.figures import find_runs, read_scalars

    for exp in ("maml_exp1", "maml_exp2", "maml_exp3"):
        (run,) = find_runs(trained / "runs" / exp)
        assert read_scalars(run)["meta/return_after"][1].size == 2


def test_fresh_process_evaluates_every_experiment(trained):
    zips = [str(model_zip(trained, exp)) for exp in EXPERIMENTS]
    cmd = [sys.executable, "-m", "carml_tools.evaluate", *zips, "--n-tasks", "3", "--out", "results/eval"]
    cmd += ["--episodes-per-task", "2", "--adaptation-episodes", "2", "--adaptation-draws", "2"]
    out = subprocess.run(cmd, cwd=trained, env=ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    with (trained / "results" / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(Path(r["model"]).parents[2].name, r["algo"], r["adaptation_steps"]) for r in rows] == [
        *[(e, "td3", "-") for e in EXPERIMENTS[:3]],
        *[(e, "maml", k) for e in EXPERIMENTS[3:] for k in ("0", "1")],
    ]
    for r in rows:  # TD3: 2 episodes per task; MAML: one deterministic episode per task and adaptation draw
        draws = 2 if r["adaptation_steps"] == "1" else 1  # the meta-policy's row needs no draws
        assert int(r["n_tasks"]) == 3 and int(r["n_draws"]) == draws
        assert int(r["n_episodes"]) == (6 if r["algo"] == "td3" else 3 * draws)
        rates = [float(r[f"{o}_rate"]) for o in ("success", "collision", "timeout")]
        assert sum(rates) == pytest.approx(1.0)
        assert float(r["return_ci_low"]) <= float(r["mean_return"]) <= float(r["return_ci_high"])
    assert (trained / "results" / "eval.md").read_text().count("\n") == 2 + len(rows)
    assert "| mean return [95% CI] |" in out.stdout


@pytest.mark.parametrize(
    ("exp", "launcher"),
    [("td3_exp1", ["-m", "rl_zoo3.enjoy"]), ("maml_exp1", ["-m", "carml_tools.zoo", "enjoy"])],
)
def test_enjoy_replays_the_model(trained, exp, launcher):
    algo = exp.split("_")[0]
    cmd = [sys.executable, *launcher, "--algo", algo, "--env", "CarmlNav-v0", "--gym-packages", "carml_envs"]
    cmd += ["-f", f"logs/{exp}", "-n", str(2 * HORIZON + 5), "--no-render", "--deterministic"]
    out = subprocess.run(cmd, cwd=trained, env=ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"Loading {Path('logs') / exp / algo / 'CarmlNav-v0_1' / 'CarmlNav-v0.zip'}" in out.stdout
    assert "Episode Reward" in out.stdout  # at least one full episode within the horizon


# The standard meta-RL benchmarks' recipes, each with the extra its env needs (None: none).
BENCHMARK_RECIPES = {
    "maml_navigation2d": None,
    "maml_navigation2d_anil": None,
    "maml_navigation2d_cavia": None,
    "maml_halfcheetah_vel": "mujoco",
    "maml_halfcheetah_dir": "mujoco",
    "maml_halfcheetah_dir_anil": "mujoco",
    "maml_halfcheetah_dir_cavia": "mujoco",
    "maml_ant_vel": "mujoco",
    "maml_ant_dir": "mujoco",
    "maml_ml1_reach": "metaworld",
    "maml_ml10": "metaworld",
    "promp_navigation2d": None,
    "promp_halfcheetah_vel": "mujoco",
}


@pytest.mark.parametrize("exp", sorted(BENCHMARK_RECIPES))
def test_benchmark_recipe_reproduces_through_make_and_trains(tmp_path, exp):
    """``make reproduce EXP=...`` launches the YAML's env from meta_rl_envs; the same command trains one
    meta-iteration at a tiny budget with the YAML's other settings."""
    extra = BENCHMARK_RECIPES[exp]
    if extra is not None:
        pytest.importorskip(extra, reason=f"the {extra} extra is not installed")
    with (ROOT / "zoo_hparams" / f"{exp}.yml").open() as f:
        ((env_id, settings),) = [(k, v) for k, v in yaml.safe_load(f).items() if k != "recipe"]
    dry = subprocess.run(
        ["make", "-n", "reproduce", f"EXP={exp}"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    algo = exp.split("_")[0]
    assert f"--algo {algo} --env {env_id} --gym-packages meta_rl_envs" in dry
    command = [
        sys.executable, "-m", "carml_tools.zoo", "train", "--algo", algo, "--env", env_id,
        "--gym-packages", "meta_rl_envs", "--conf-file", str(ROOT / "zoo_hparams" / f"{exp}.yml"),
        "-f", "logs", "--seed", "0", "--eval-freq", "-1", "--num-threads", "1", "-n", "100000",
        "--hyperparams", "meta_batch_size:2", "fast_batch_size:1", "n_envs:2",
        "callback:[{'sb3_maml.common.callbacks.StopAfterMetaIterations':{'max_meta_iterations':1}}]",
    ]  # fmt: skip
    out = subprocess.run(command, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    from sb3_maml import MAML, ProMP

    model = {"maml": MAML, "promp": ProMP}[algo].load(
        tmp_path / "logs" / algo / f"{env_id}_1" / f"{env_id}.zip", device="cpu"
    )
    adapted = (settings.get("adapted_params", "all"), settings.get("context_size", 0))
    assert (model.adapted_params, model.context_size) == adapted
    if algo == "maml":
        assert (model.fast_lr, model.max_kl) == (settings["fast_lr"], settings["max_kl"])
    else:
        # rl_zoo3 passes learning_rate as a constant schedule (as to SB3's PPO)
        assert (model.fast_lr, model.outer_learning_rate(1.0)) == (
            settings["fast_lr"],
            settings["learning_rate"],
        )
    import gymnasium as gym

    import meta_rl_envs  # noqa: F401

    # One meta-iteration (two tasks, one episode each, inner and validation, each at most the horizon),
    # then the callback stops the second at its first vector step of 2 envs.
    assert 0 < model.num_timesteps <= 2 * 2 * gym.spec(env_id).max_episode_steps + 2


# The hidden-task families' recipes (issue 18): blind and oracle PPO, MAML, pretrained and RL² on each
# family, Meta-SGD and two inner steps on the dynamics, ProMP on both: (env id, the observation the agent
# sees, rl_zoo3's algo, tiny flags).
STOP_AFTER_ONE = "callback:[{'sb3_maml.common.callbacks.StopAfterMetaIterations':{'max_meta_iterations':1}}]"
PPO_TINY = ["-n", "1200", "--hyperparams", "n_envs:8", "n_steps:150", "batch_size:300"]
META_TINY = [
    "-n", "100000", "--hyperparams", "n_envs:4", "meta_batch_size:2", "fast_batch_size:2", STOP_AFTER_ONE,
]  # fmt: skip
RL2_TINY = ["-n", "256", "--hyperparams", "n_envs:4", "n_steps:32", "batch_size:64", "n_epochs:1"]
FAMILY_RECIPES = {
    "ppo_hidden_goal": ("CarmlNavHiddenGoal-v0", 135, "ppo", PPO_TINY),
    "ppo_hidden_goal_oracle": ("CarmlNavHiddenGoal-v0", 138, "ppo", PPO_TINY),
    "ppo_dynamics": ("CarmlNavDynamics-v0", 135, "ppo", PPO_TINY),
    "ppo_dynamics_oracle": ("CarmlNavDynamics-v0", 138, "ppo", PPO_TINY),
    "ppo_dynamics_oracle_mirrored": ("CarmlNavDynamics-v0", 138, "ppo", PPO_TINY),
    "maml_hidden_goal": ("CarmlNavHiddenGoal-v0", 135, "maml", META_TINY),
    "promp_hidden_goal": ("CarmlNavHiddenGoal-v0", 135, "promp", META_TINY),
    "promp_hidden_goal_cavia": ("CarmlNavHiddenGoal-v0", 135, "promp", META_TINY),
    "promp_hidden_goal_anil": ("CarmlNavHiddenGoal-v0", 135, "promp", META_TINY),
    "pretrained_hidden_goal": ("CarmlNavHiddenGoal-v0", 135, "pretrained", META_TINY),
    "ppo_lstm_hidden_goal": ("CarmlNavHiddenGoal-v0", 135 + 2 + 2, "ppo_lstm", RL2_TINY),
    "maml_dynamics": ("CarmlNavDynamics-v0", 135, "maml", META_TINY),
    "maml_dynamics_cavia": ("CarmlNavDynamics-v0", 135, "maml", META_TINY),
    "maml_dynamics_anil": ("CarmlNavDynamics-v0", 135, "maml", META_TINY),
    "maml_dynamics_metasgd": ("CarmlNavDynamics-v0", 135, "maml", META_TINY),
    "maml_dynamics_2step": ("CarmlNavDynamics-v0", 135, "maml", META_TINY),
    "pretrained_dynamics": ("CarmlNavDynamics-v0", 135, "pretrained", META_TINY),
    "promp_dynamics": ("CarmlNavDynamics-v0", 135, "promp", META_TINY),
    "ppo_lstm_dynamics": ("CarmlNavDynamics-v0", 135 + 2 + 2, "ppo_lstm", RL2_TINY),
}  # fmt: skip


@pytest.mark.parametrize("exp", sorted(FAMILY_RECIPES))
def test_family_recipe_reproduces_through_make_and_trains_on_its_family(tmp_path, exp):
    """``make reproduce EXP=...`` launches the family's id from carml_envs with the recipe's algorithm; the
    launcher's command trains a tiny budget, and the zip is evaluated on the family's held-out tasks with the
    run's own settings (RL²: its trials' K from the run's config)."""
    env_id, obs_dim, algo, tiny = FAMILY_RECIPES[exp]
    dry = subprocess.run(
        ["make", "-n", "reproduce", f"EXP={exp}"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    assert (
        f"--algo {algo} --env {env_id} --gym-packages carml_envs" in dry and "-m carml_tools.zoo train" in dry
    )
    command = [
        sys.executable, "-m", "carml_tools.zoo", "train", "--algo", algo, "--env", env_id,
        "--gym-packages", "carml_envs", "--conf-file", str(ROOT / "zoo_hparams" / f"{exp}.yml"),
        "-f", "logs", "--seed", "0", "--eval-freq", "-1", "--num-threads", "1", *tiny,
    ]  # fmt: skip
    out = subprocess.run(command, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    zip_path = tmp_path / "logs" / algo / f"{env_id}_1" / f"{env_id}.zip"
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    from sb3_maml import MAML, ProMP

    cls = {"ppo": PPO, "maml": MAML, "pretrained": MAML, "promp": ProMP, "ppo_lstm": RecurrentPPO}[algo]
    assert cls.load(zip_path, device="cpu").observation_space.shape == (obs_dim,)
    rows = main_evaluate(
        [str(zip_path), "--n-tasks", "2", "--adaptation-draws", "1", "--out", str(tmp_path / "eval")]
    )
    assert {(r.algo, r.n_tasks) for r in rows} == {({"pretrained": "maml"}.get(algo, algo), 2)}


# PEARL's recipes: (env id, the gym package, the extra its env needs), trained by the launcher at a tiny
# budget with the recipe's other settings.
PEARL_RECIPES = {
    "pearl_hidden_goal": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_pose": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_oracle": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_oracle_scale1": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_scale1": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_pose_scale1": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_scale1_kl": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_decoder": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_pose_decoder": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_hidden_goal_pose_decoder10": ("CarmlNavHiddenGoal-v0", "carml_envs", None),
    "pearl_dynamics": ("CarmlNavDynamics-v0", "carml_envs", None),
    "pearl_dynamics_scale1": ("CarmlNavDynamics-v0", "carml_envs", None),
    "pearl_halfcheetah_vel": ("HalfCheetahVel-v0", "meta_rl_envs", "mujoco"),
}
PEARL_TINY = [
    "-n", "700", "--hyperparams", "n_envs:2", "n_tasks_sample:2", "n_train_tasks:2", "n_initial_steps:20",
    "n_steps_prior:20", "n_extra_rl_steps_posterior:20", "gradient_steps:2", "meta_batch_size:2",
    "batch_size:8", "embedding_batch_size:4",
]  # fmt: skip


@pytest.mark.parametrize("exp", sorted(PEARL_RECIPES))
def test_pearl_recipe_reproduces_through_make_and_trains(tmp_path, exp):
    """``make reproduce EXP=pearl_...`` launches rl_zoo3's ``pearl`` on the recipe's env; the launcher trains
    a tiny budget with the recipe's other settings, and the zip is scored after 0 and 1 context episodes."""
    env_id, package, extra = PEARL_RECIPES[exp]
    if extra is not None:
        pytest.importorskip(extra, reason=f"the {extra} extra is not installed")
    with (ROOT / "zoo_hparams" / f"{exp}.yml").open() as f:
        settings = yaml.safe_load(f)[env_id]
    dry = subprocess.run(
        ["make", "-n", "reproduce", f"EXP={exp}"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    assert f"--algo pearl --env {env_id} --gym-packages {package}" in dry
    command = [
        sys.executable, "-m", "carml_tools.zoo", "train", "--algo", "pearl", "--env", env_id,
        "--gym-packages", package, "--conf-file", str(ROOT / "zoo_hparams" / f"{exp}.yml"),
        "-f", "logs", "--seed", "0", "--eval-freq", "-1", "--num-threads", "1", *PEARL_TINY,
    ]  # fmt: skip
    out = subprocess.run(command, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    zip_path = tmp_path / "logs" / "pearl" / f"{env_id}_1" / f"{env_id}.zip"
    from sb3_maml import PEARL

    model = PEARL.load(zip_path, device="cpu")
    assert (model.latent_dim, model.kl_lambda, model.reward_scale) == (
        settings["latent_dim"], settings["kl_lambda"], settings["reward_scale"],
    )  # fmt: skip
    assert model.num_timesteps >= 700 and model._iterations >= 1
    if package == "carml_envs":
        rows = main_evaluate(
            [str(zip_path), "--n-tasks", "2", "--num-steps", "0", "1", "--adaptation-draws", "1",
             "--out", str(tmp_path / "eval")]
        )  # fmt: skip
        assert [(r.algo, r.adaptation_steps, r.n_tasks) for r in rows] == [
            ("pearl", "0", 2),
            ("pearl", "1", 2),
        ]


def test_every_recipe_is_trained_by_one_of_these_tests():
    """A recipe added to zoo_hparams/ without a tiny-budget training test here would ship untested."""
    tested = {*EXPERIMENTS, *RECIPES, *BENCHMARK_RECIPES, *FAMILY_RECIPES, *PEARL_RECIPES}
    assert tested == {p.stem for p in (ROOT / "zoo_hparams").glob("*.yml")}
