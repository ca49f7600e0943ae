"""``carml_tools.zoo``: MAML in rl_zoo3's table, the batched env it swaps in, its callbacks, the Makefile."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

import carml_envs
from carml_tools.zoo import main, register_maml, sample_maml_params
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML
from sb3_maml.common.callbacks import StopAfterMetaIterations
from sb3_maml.common.env_util import auto_vec_env

ROOT = Path(__file__).resolve().parents[1]


def test_register_puts_maml_in_rl_zoo3_table():
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    register_maml()
    register_maml()
    assert ALGOS["maml"] is ALGOS["pretrained"] is MAML
    assert HYPERPARAMS_SAMPLER["maml"] is HYPERPARAMS_SAMPLER["pretrained"] is sample_maml_params
    assert ALGOS["td3"].__name__ == "TD3"  # the stock entries stay


def test_optuna_sampler_gives_valid_maml_arguments():
    import optuna

    trial = optuna.trial.FixedTrial(
        {
            "fast_lr": 0.05,
            "learn_fast_lr": True,
            "max_kl": 0.02,
            "log_std_init": -0.5,
            "one_minus_gae_lambda": 0.05,
            "one_minus_gamma": 0.01,
        }
    )
    params = sample_maml_params(trial, 2, 4, {})
    assert params["gamma"] == pytest.approx(0.99) and params["gae_lambda"] == pytest.approx(0.95)
    model = MAML("MlpPolicy", carml_envs.CarmlNavVecEnv(4), meta_batch_size=2, fast_batch_size=2, **params)
    assert model.policy.log_std.detach().numpy() == pytest.approx([-0.5, -0.5])
    assert model.fast_lr == 0.05 and model.max_kl == 0.02
    assert model.learn_fast_lr and th.allclose(
        model.inner_loop().fast_lr, th.full((model.policy.log_fast_lr.numel(),), 0.05)
    )


@pytest.mark.slow
def test_rl_zoo3_optimize_runs_maml_trials_scored_on_the_yamls_env(tmp_path):
    # rl_zoo3's own optuna path (-optimize) with the MAML sampler: two tiny trials, in this process. The
    # trials' evaluation env has the YAML's env_kwargs (horizon 5), which rl_zoo3 alone would drop.
    conf = tmp_path / "tiny.yml"
    conf.write_text(
        "CarmlNav-v0:\n  n_timesteps: 40\n  policy: MlpPolicy\n  n_envs: 4\n  meta_batch_size: 2\n"
        "  fast_batch_size: 2\n  env_kwargs:\n    horizon: 5\n"
    )
    main(
        ["train", "--algo", "maml", "--env", "CarmlNav-v0", "--conf-file", str(conf), "-f", str(tmp_path)]
        + ["-optimize", "--n-trials", "2", "--n-jobs", "1", "--sampler", "random", "--pruner", "none"]
        + ["--n-evaluations", "1", "--eval-episodes", "3", "--seed", "0", "--no-optim-plots"]
        + ["--optimization-log-path", str(tmp_path / "trials")]
    )
    (report,) = (tmp_path / "maml").rglob("report_*.csv")
    lines = report.read_text().strip().splitlines()
    assert len(lines) == 3 and "params_fast_lr" in lines[0]
    for trial in ("trial_0", "trial_1"):
        lengths = np.load(tmp_path / "trials" / trial / "evaluations.npz")["ep_lengths"]
        assert lengths.size == 3 and lengths.max() <= 5


def test_batched_env_gives_rl_zoo3s_transitions(tmp_path):
    kwargs = {"reward": "r2", "horizon": 25}
    ours = make_vec_env(
        "CarmlNav-v0", 3, seed=7, env_kwargs=kwargs, monitor_dir=str(tmp_path), vec_env_cls=auto_vec_env
    )
    reference = make_vec_env("CarmlNav-v0", 3, seed=7, env_kwargs=kwargs, vec_env_cls=DummyVecEnv)
    assert isinstance(ours, VecMonitor) and isinstance(ours.venv, carml_envs.CarmlNavVecEnv)
    assert ours.venv.get_attr("config")[0].reward == "r2" and ours.venv.get_attr("config")[0].horizon == 25
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(ours.reset(), reference.reset(), atol=1e-5)
    n_done = 0
    for _ in range(60):  # more than two horizons: auto-resets to fresh tasks included
        actions = rng.uniform(-1, 1, size=(3, 2)).astype(np.float32)
        obs, rew, done, infos = ours.step(actions)
        ref_obs, ref_rew, ref_done, ref_infos = reference.step(actions)
        np.testing.assert_allclose(obs, ref_obs, atol=1e-5)
        np.testing.assert_allclose(rew, ref_rew, atol=1e-5)
        np.testing.assert_array_equal(done, ref_done)
        for i in np.flatnonzero(done):
            assert infos[i]["episode"]["r"] == pytest.approx(ref_infos[i]["episode"]["r"], abs=1e-4)
        n_done += int(done.sum())
    assert n_done >= 3
    # Episodes still land in rl_zoo3's monitor file (its folder, its "0" name).
    lines = (tmp_path / "0.monitor.csv").read_text().strip().splitlines()
    assert len(lines) == 2 + n_done


def test_other_envs_keep_rl_zoo3s_default():
    venv = make_vec_env("Pendulum-v1", 2, seed=0, vec_env_cls=auto_vec_env)
    assert isinstance(venv, DummyVecEnv) and venv.num_envs == 2


def test_stop_after_meta_iterations_counts_the_runs_iterations_on_the_model():
    model = MAML("MlpPolicy", Navigation2DVecEnv(2), meta_batch_size=1, fast_batch_size=2)
    model._run_start_iteration = model._n_updates = 5  # as learn() sets it when a run starts

    def verdicts(callback: StopAfterMetaIterations, n: int) -> list[bool]:
        out = []
        for _ in range(n):
            callback.on_rollout_start()
            out.append(callback.on_step())
            model._n_updates += 1  # the meta-iteration's step
        return out

    callback = StopAfterMetaIterations(max_meta_iterations=2)
    callback.init_callback(model)
    assert verdicts(callback, 3) == [True, True, False]
    model._n_updates = 6  # a run continued from its checkpoint after 1 iteration: a fresh callback
    callback = StopAfterMetaIterations(max_meta_iterations=2)
    callback.init_callback(model)
    assert verdicts(callback, 2) == [True, False]
    with pytest.raises(ValueError, match=">= 1"):
        StopAfterMetaIterations(0)
    with pytest.raises(TypeError, match="int"):
        StopAfterMetaIterations(2.5)


@pytest.mark.parametrize("argv", [[], ["fly"], ["--algo", "maml"]])
def test_launcher_rejects_unknown_scripts(argv):
    with pytest.raises(ValueError, match=r"train\|enjoy"):
        main(argv)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("exp", "module"),
    [
        ("td3_exp3", "-m rl_zoo3.train --algo td3"),
        ("maml_exp2", "-m carml_tools.zoo train --algo maml"),
        ("pretrained", "-m carml_tools.zoo train --algo pretrained"),
        ("ppo", "-m carml_tools.zoo train --algo ppo"),
    ],
)
def test_make_reproduce_runs_the_experiment_yaml(exp, module):
    out = subprocess.run(["make", "-n", "reproduce", f"EXP={exp}"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert module in out.stdout
    assert f"--conf-file zoo_hparams/{exp}.yml -f logs/{exp} -tb runs/{exp}" in out.stdout


@pytest.mark.slow
def test_make_reproduce_names_the_valid_experiments():
    out = subprocess.run(["make", "reproduce", "EXP=td3_exp9"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode != 0
    assert "maml_exp1" in out.stdout and "td3_exp3" in out.stdout


def test_stripped_td3_copy_acts_identically_and_is_small(tmp_path):
    import gymnasium as gym
    from stable_baselines3 import TD3

    from carml_tools.zoo import strip_for_acting

    model = TD3("MlpPolicy", gym.make("CarmlNav-v0"), learning_starts=10, batch_size=8, seed=0)
    model.learn(20)
    model.save(tmp_path / "full.zip")
    strip_for_acting("td3", str(tmp_path / "full.zip"), str(tmp_path / "small.zip"))
    small = TD3.load(tmp_path / "small.zip")
    obs = np.random.default_rng(0).uniform(0, 5, size=(16, 135)).astype(np.float32)
    np.testing.assert_array_equal(
        small.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    assert all(float(p.detach().abs().sum()) == 0 for p in small.policy.critic.parameters())
    assert (tmp_path / "small.zip").stat().st_size < 0.5 * (tmp_path / "full.zip").stat().st_size
    with pytest.raises(ValueError, match="unknown algo"):
        strip_for_acting("nope", str(tmp_path / "full.zip"), str(tmp_path / "x.zip"))


def test_stripped_recurrent_ppo_copy_acts_identically_without_adams_moments(tmp_path):
    from sb3_contrib import RecurrentPPO

    from carml_envs import CarmlNavVecEnv
    from carml_tools.zoo import strip_for_acting
    from sb3_maml import TrialVecEnv

    env = TrialVecEnv(CarmlNavVecEnv(2, horizon=10), episodes_per_trial=2)
    model = RecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=32, n_epochs=1, seed=0)
    model.learn(32)
    assert model.policy.optimizer.state  # trained: Adam holds moments
    model.save(tmp_path / "full.zip")
    strip_for_acting("ppo_lstm", str(tmp_path / "full.zip"), str(tmp_path / "small.zip"))
    small = RecurrentPPO.load(tmp_path / "small.zip")
    assert not small.policy.optimizer.state
    obs = np.random.default_rng(0).uniform(0, 1, size=(3, 139)).astype(np.float32)
    starts = np.ones(3, dtype=bool)
    (a, _), (b, _) = (m.predict(obs, episode_start=starts, deterministic=True) for m in (small, model))
    np.testing.assert_array_equal(a, b)
    assert (tmp_path / "small.zip").stat().st_size < 0.6 * (tmp_path / "full.zip").stat().st_size


def recipe_block(exp: str) -> dict:
    import yaml

    with (ROOT / "zoo_hparams" / f"{exp}.yml").open() as f:
        return yaml.safe_load(f).get("recipe") or {}


def test_no_recipe_repeats_a_key():
    """PyYAML keeps the last of two equal keys silently: a stray ``Env-v0: text`` line above a recipe's real
    block once parsed, its text lost without a word. Every mapping of every recipe has each key once."""
    import yaml

    class Strict(yaml.SafeLoader):
        pass

    def mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict:
        keys = [loader.construct_object(k) for k, _ in node.value]
        assert len(keys) == len(set(keys)), f"repeated key in {node.start_mark}"
        return loader.construct_mapping(node)

    Strict.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    with pytest.raises(AssertionError, match="repeated key"):
        yaml.load("a: 1\nb: 2\na: 3\n", Loader=Strict)
    for path in sorted((ROOT / "zoo_hparams").glob("*.yml")):
        assert isinstance(yaml.load(path.read_text(), Loader=Strict), dict), path


@pytest.mark.slow
def test_a_recipe_declares_its_starting_agent_and_make_passes_it_or_the_override():
    assert recipe_block("maml_warm")["init"] == "trained_agents/pretrained/CarmlNav-v0_1/CarmlNav-v0.zip"
    assert (ROOT / recipe_block("maml_warm")["init"]).is_file()

    def dry(*args: str) -> str:
        return subprocess.run(
            ["make", "-n", "reproduce", *args], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout

    assert "-i trained_agents/pretrained/CarmlNav-v0_1/CarmlNav-v0.zip" in dry("EXP=maml_warm")
    assert "-i other.zip" in dry("EXP=maml_warm", "INIT=other.zip")
    assert " -i " not in dry("EXP=maml")  # no init declared: a fresh start


@pytest.mark.slow
@pytest.mark.parametrize("exp", sorted(p.stem for p in (ROOT / "zoo_hparams").glob("*.yml")))
def test_a_declared_ship_folder_is_the_recipes_algo_and_env_and_make_ship_uses_it(exp):
    import yaml

    with (ROOT / "zoo_hparams" / f"{exp}.yml").open() as f:
        data = yaml.safe_load(f)
    ship = recipe_block(exp).get("ship")
    out = subprocess.run(["make", "-n", "ship", f"EXP={exp}"], cwd=ROOT, capture_output=True, text=True)
    if ship is None:
        assert "declares no ship folder" in out.stdout
        return
    (env_id,) = [key for key in data if key != "recipe"]
    algo, _, run = ship.partition("/")
    assert algo == recipe_block(exp).get("algo", exp.split("_")[0])
    assert run.rpartition("_")[0] == env_id and run.rpartition("_")[2].isdigit()
    assert f"trained_agents/{ship}.new" in out.stdout and f"logs/{exp}/{algo}/{env_id}_" in out.stdout
    if env_id.startswith("CarmlNav"):
        exporter = "figures --export-curve"
    elif algo == "pearl":  # no success on a standard benchmark: its training return, asked for by name
        exporter = "figures --curve-tag rollout/ep_rew_mean --export-curve"
    else:
        exporter = "benchmark_curves export"
    assert f"ls -d runs/{exp}/{env_id}/" in out.stdout and f"-m carml_tools.{exporter}" in out.stdout
