"""The shipped agents in ``trained_agents/`` (rl_zoo3's layout): each loads in a fresh process, through
the commands the README gives, and acts on CarmlNav-v0 with the env settings of its own run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from carml_tools.figures import CURVE_FILE, read_curve

ROOT = Path(__file__).resolve().parents[1]
AGENTS = ROOT / "trained_agents"
# algo -> the enjoy module that knows it (stock rl_zoo3 for SB3's algorithms, carml_tools.zoo for MAML's).
SHIPPED = {
    "maml": ["-m", "carml_tools.zoo", "enjoy"],
    "pretrained": ["-m", "carml_tools.zoo", "enjoy"],
    "td3": ["-m", "rl_zoo3.enjoy"],
    "ppo": ["-m", "rl_zoo3.enjoy"],
}


# (algo, exp id): maml's run 2 is maml_warm (MAML from the pretrained agent, with Meta-SGD).
RUNS = [(algo, 1) for algo in sorted(SHIPPED)] + [("maml", 2)]


@pytest.mark.parametrize(("algo", "exp_id"), RUNS)
def test_shipped_agent_has_rl_zoo3s_layout(algo, exp_id):
    run = AGENTS / algo / f"CarmlNav-v0_{exp_id}"
    assert (run / "CarmlNav-v0.zip").stat().st_size < 1_000_000
    for name in ("config.yml", "args.yml"):
        assert (run / "CarmlNav-v0" / name).is_file()


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "exp_id"), RUNS)
def test_shipped_agent_enjoys_in_a_fresh_process(algo, exp_id):
    command = [sys.executable, *SHIPPED[algo], "--algo", algo, "--env", "CarmlNav-v0"]
    command += ["--gym-packages", "carml_envs", "-f", str(AGENTS), "--exp-id", str(exp_id)]
    command += ["--no-render", "-n", "40", "--deterministic", "--num-threads", "1"]
    out = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"Loading {AGENTS / algo / f'CarmlNav-v0_{exp_id}' / 'CarmlNav-v0.zip'}" in out.stdout


@pytest.mark.slow
@pytest.mark.parametrize("exp_id", [1, 2])
def test_shipped_maml_adapts_in_a_fresh_process(exp_id):
    # The adapted policy, the result the README reports: one inner step on a held-out layout, then acts.
    script = f"""
import numpy as np
from carml_tools.evaluate import held_out_tasks, saved_env_kwargs
import carml_envs
zip_path = "trained_agents/maml/CarmlNav-v0_{exp_id}/CarmlNav-v0.zip"
kwargs = saved_env_kwargs(zip_path)
from sb3_maml import MAML
model = MAML.load(zip_path, env=carml_envs.CarmlNavVecEnv(20, **kwargs), device="cpu")
task = held_out_tasks(1, kwargs, seed=0)[0]
policy = model.adapt(task)
obs = model.get_env().reset()
action, _ = policy.predict(obs, deterministic=True)
assert action.shape == (20, 2) and np.isfinite(action).all()
# The inner step moved the parameters (maml_warm's learned step sizes are ~0.002, so the actions, often
# clipped at the bounds, may agree to 1e-5; the parameters may not).
assert not np.array_equal(policy.params.numpy(), model.policy.get_flat_actor_params().detach().numpy())
print("adapted")
"""
    command = [sys.executable, "-c", script]
    out = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("adapted")


# The hidden-task families' shipped agents (issue 18): trained_agents/<algo>/<family id>_<n>/.
FAMILY_RUNS = sorted(
    (p.parents[1].name, p.stem, int(p.parent.name.rpartition("_")[2]))
    for p in AGENTS.glob("*/CarmlNav?*-v0_*/CarmlNav*-v0.zip")
)
ENJOY = {
    **SHIPPED,
    "ppo_lstm": ["-m", "rl_zoo3.enjoy"],
    "promp": ["-m", "carml_tools.zoo", "enjoy"],
    "pearl": ["-m", "carml_tools.zoo", "enjoy"],  # acts on the prior's mean z
}


def test_the_families_ship_their_agents():
    assert ("maml", "CarmlNavHiddenGoal-v0", 1) in FAMILY_RUNS


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "env_id", "exp_id"), FAMILY_RUNS)
def test_a_family_agent_has_rl_zoo3s_layout_and_enjoys_in_a_fresh_process(algo, env_id, exp_id):
    run = AGENTS / algo / f"{env_id}_{exp_id}"
    assert (run / f"{env_id}.zip").stat().st_size < 1_000_000
    for name in ("config.yml", "args.yml"):
        assert (run / env_id / name).is_file()
    command = [sys.executable, *ENJOY[algo], "--algo", algo, "--env", env_id]
    command += ["--gym-packages", "carml_envs", "-f", str(AGENTS), "--exp-id", str(exp_id)]
    command += ["--no-render", "-n", "40", "--deterministic", "--num-threads", "1"]
    out = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"Loading {run / f'{env_id}.zip'}" in out.stdout


CURVES = sorted(AGENTS.glob(f"*/CarmlNav*-v0_*/CarmlNav*-v0/{CURVE_FILE}"))


def test_some_family_agents_ship_their_training_curve():
    """make ship exports it; the agents shipped before it did have none (their TensorBoard logs are gone)."""
    assert {p.parents[2].name for p in CURVES} >= {"pretrained", "promp"}


@pytest.mark.parametrize("curve", CURVES, ids=lambda p: "/".join(p.parts[-4:-2]))
def test_a_shipped_curve_is_a_training_run_of_its_algorithm(curve):
    tag, steps, seconds, success = read_curve(curve)
    on_policy_meta = curve.parents[2].name in {"maml", "pretrained", "promp"}
    assert tag == ("meta/success_after" if on_policy_meta else "rollout/success_rate")
    assert steps.size > 1 and np.all(np.diff(steps) > 0) and np.all(np.diff(seconds) >= 0)
    assert np.all((success >= 0) & (success <= 1))


# The standard meta-RL benchmarks' shipped agents (issue 21): trained_agents/<algo>/<benchmark id>_<n>/.
BENCHMARK_RUNS = sorted(p for p in AGENTS.glob("*/*-v0_*/*-v0.zip") if not p.stem.startswith("CarmlNav"))


@pytest.mark.slow
@pytest.mark.parametrize("zip_path", BENCHMARK_RUNS, ids=lambda p: p.parent.name)
def test_a_benchmark_agent_adapts_on_a_test_task_in_a_fresh_process(zip_path):
    env_id = zip_path.stem
    assert zip_path.stat().st_size < 1_000_000
    for name in ("config.yml", "args.yml", "curve.csv"):
        assert (zip_path.parent / env_id / name).is_file()
    # MAML's step moves the actor's weights; PEARL's context episode moves z off the unit prior.
    if zip_path.parents[1].name == "pearl":
        load, adapted = "PEARL", "policy.var.max() < 1 and policy.mu.abs().max() > 0"
    else:
        load = "MAML"
        adapted = (
            "not np.array_equal(policy.params.numpy(), model.policy.get_flat_actor_params().detach().numpy())"
        )
    script = f"""
import numpy as np
from sb3_maml import {load}
from sb3_maml.common.env_util import make_meta_vec_env
env = make_meta_vec_env("{env_id}", 1, 2)
model = {load}.load("{zip_path}", env=env, device="cpu")
task = env.env_method("sample_tasks", 1, "test", indices=[0])[0][0]
policy = model.adapt(task, n_episodes=2)
assert {adapted}
action, _ = policy.predict(env.reset(), deterministic=True)
assert action.shape == (2, *env.action_space.shape) and np.isfinite(action).all()
print("adapted")
"""
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("adapted")


ZIPS = sorted([*AGENTS.glob("*/*-v0_*/*-v0.zip"), *(ROOT / "tests" / "data").glob("*.zip")])


@pytest.mark.parametrize("zip_path", ZIPS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_shipped_zip_loads_in_this_layout(zip_path):
    """Zips saved before the package's layout pickle ``sb3_maml.policies.MAMLPolicy``: the alias module must
    keep them loading, and they load as the class of their folder's algorithm."""
    from rl_zoo3.utils import ALGOS

    from carml_tools.zoo import register_maml
    from sb3_maml import MAMLPolicy

    register_maml()
    algo = zip_path.parts[-3] if zip_path.is_relative_to(AGENTS) else "maml"
    model = ALGOS[algo].load(zip_path, device="cpu")
    assert isinstance(model, ALGOS[algo])
    if algo in ("maml", "pretrained", "promp"):
        assert isinstance(model.policy, MAMLPolicy)


def test_every_callback_a_recipe_or_config_names_is_exported():
    """The zoo YAMLs and shipped configs name callbacks and wrappers as ``sb3_maml.<Name>``; each must be an
    export of the package (rl_zoo3 imports the module before the last dot and takes the attribute)."""
    import re

    import sb3_maml

    files = [*(ROOT / "zoo_hparams").glob("*.yml"), *AGENTS.glob("*/*/*/config.yml")]
    names = {m for f in files for m in re.findall(r"\bsb3_maml\.(\w+)", f.read_text())}
    assert {"StopAfterMetaIterations", "EpisodeReturnLogger", "TrialVecEnv"} <= names
    assert sorted(n for n in names if not hasattr(sb3_maml, n)) == []
