"""SB3 behaviour of every meta-algorithm in ``sb3_maml.META_ALGORITHMS``: save/load, exact resume, callbacks,
seeding, learning twice, bad input and non-finite data, each test run once per algorithm. What needs no
inner loop (atomic saves, load errors, ``load_untrusted``, seeds through save/load, stopping callbacks, the
progress bar and SB3's ``EvalCallback``, learning twice) runs on the off-policy algorithms of
``OFF_POLICY_META_ALGORITHMS`` too (``every_algo``; their own behaviour is tested in their files).

A new algorithm joins by its registry entry and a row of ``CASES`` (its tiny, fast constructor kwargs, the
settings whose state a resumed run must carry, and that state); ``test_every_registered_algorithm_has_a_case``
fails until it has one. What only one algorithm has (TRPO's line search, Meta-SGD, the curvature dtype,
ProMP's clipping and KL penalty) is tested in its own file, the adapted parameters' maths in
tests/test_adapted_parameters.py."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from carml_tools.log_rows import capture_logs
from meta_rl_envs.navigation import HORIZON, Navigation2DEnv, Navigation2DVecEnv
from sb3_maml import (
    META_ALGORITHMS,
    OFF_POLICY_META_ALGORITHMS,
    MetaAlgorithm,
    MetaCheckpointCallback,
    StopAfterMetaIterations,
)

TINY = dict(meta_batch_size=2, fast_batch_size=2, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))
STEPS_PER_ITERATION = 2 * 4 * HORIZON  # (inner + validation) x 4 envs x 100 steps
WIDE_NET = dict(policy_kwargs=dict(net_arch=dict(pi=[16], vf=[16])))  # a value net with a hidden layer


@dataclass(frozen=True)
class Case:
    """One algorithm's row: ``kwargs`` on top of ``TINY`` keep its meta-iterations fast; ``resume`` names
    the settings (kwargs on top of those) whose state a zip must carry for an exact resume; ``state`` reads
    the state beyond the actor parameters that a resumed run must end with (compared with ==)."""

    kwargs: dict[str, Any] = field(default_factory=dict)
    resume: dict[str, dict[str, Any]] = field(default_factory=dict)
    state: Callable[[MetaAlgorithm], Any] = lambda model: None


def _meta_sgd_step_sizes(model: MetaAlgorithm) -> list[float] | None:
    return model.policy.log_fast_lr.tolist() if model.learn_fast_lr else None


# Every algorithm's resume also runs with both baselines (value net: its Adam moments travel in the zip) and
# with each choice of what adapts (ANIL's head, CAVIA's context).
SHARED_RESUMES = {
    "linear": dict(baseline="linear", **WIDE_NET),
    "value_net": dict(baseline="value_net", **WIDE_NET),
    "anil": dict(adapted_params="head"),
    "cavia": dict(adapted_params="context", context_size=2),
}

CASES: dict[str, Case] = {
    "maml": Case(
        resume={"meta_sgd": dict(learn_fast_lr=True, **WIDE_NET)},  # the step sizes and their Adam
        state=_meta_sgd_step_sizes,
    ),
    "promp": Case(
        kwargs=dict(n_epochs=3),
        resume={"adaptive_penalty": dict(adaptive_inner_kl_penalty=True)},  # the penalty's coefficients
        state=lambda model: list(model.inner_kl_coef),
    ),
}

ALGORITHMS = list(META_ALGORITHMS)
RESUMES = [
    pytest.param(name, kwargs, id=f"{name}-{variant}")
    for name in ALGORITHMS
    for variant, kwargs in {**SHARED_RESUMES, **(CASES[name].resume if name in CASES else {})}.items()
]
# Out of process, ANIL's head is MAML's state under another mask; CAVIA's context is new state: it runs.
FRESH_RESUMES = [p for p in RESUMES if not p.id.endswith("-anil")]


@pytest.fixture(params=ALGORITHMS)
def algo(request) -> str:
    return request.param


EVERY_ALGORITHM: dict[str, type[BaseAlgorithm]] = {**META_ALGORITHMS, **OFF_POLICY_META_ALGORITHMS}
# The off-policy algorithms' tiny settings on Navigation2DVecEnv(2): the initial steps are one 100-step
# episode on each of 4 training tasks (400 transitions), then each iteration collects whole episodes on 2
# tasks (60 steps from the prior, 60 from the posterior: 400 transitions) and takes 3 gradient steps.
OFF_POLICY_TINY: dict[str, dict[str, Any]] = {
    "pearl": dict(
        n_train_tasks=4, n_initial_steps=50, n_steps_prior=60, n_extra_rl_steps_posterior=60,
        gradient_steps=3, batch_size=16, embedding_batch_size=8, meta_batch_size=3, n_tasks_sample=2,
        buffer_size=2000, policy_kwargs=dict(net_arch=[16, 16], encoder_arch=[16]),
    ),
}  # fmt: skip
# The transitions of a first learn that ends after one (meta-)iteration.
ONE_ITERATION = {**{name: STEPS_PER_ITERATION for name in META_ALGORITHMS}, "pearl": 800}


@pytest.fixture(params=list(EVERY_ALGORITHM))
def every_algo(request) -> str:
    return request.param


def any_model(algo: str, seed: int = 0, env: Any = None, **kwargs) -> BaseAlgorithm:
    """``tiny_model`` for a meta-algorithm, the tiny settings above for an off-policy one."""
    if algo in META_ALGORITHMS:
        return tiny_model(algo, seed=seed, env=env, **kwargs)
    env = Navigation2DVecEnv(2) if env is None else env
    return EVERY_ALGORITHM[algo]("MlpPolicy", env, seed=seed, **{**OFF_POLICY_TINY[algo], **kwargs})


def all_params(model: BaseAlgorithm) -> th.Tensor:
    """Every parameter of the policy (actor, critics or value net, encoder), flat."""
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


@pytest.fixture(autouse=True)
def full_length_episodes(monkeypatch):
    """Point episodes that never reach their goal (a random walk does now and then), so the tests here
    can count transitions: every episode is the horizon long."""
    monkeypatch.setattr("meta_rl_envs.navigation.GOAL_TOLERANCE", 0.0)


def tiny_model(algo: str, seed: int = 0, env: Any = None, **kwargs) -> MetaAlgorithm:
    env = Navigation2DVecEnv(4) if env is None else env
    return META_ALGORITHMS[algo]("MlpPolicy", env, seed=seed, **{**TINY, **CASES[algo].kwargs, **kwargs})


def params_of(model: MetaAlgorithm) -> th.Tensor:
    return model.policy.get_flat_actor_params()


def test_every_registered_algorithm_has_a_case():
    assert set(CASES) == set(META_ALGORITHMS), "add a row to CASES for each algorithm in META_ALGORITHMS"
    assert set(OFF_POLICY_TINY) == set(OFF_POLICY_META_ALGORITHMS) == set(ONE_ITERATION) - set(CASES)


def fresh_process_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}


# --- save / load ---------------------------------------------------------------------------------------


def test_save_load_predicts_identically_and_learning_continues(tmp_path, algo):
    model = tiny_model(algo)
    model.learn(STEPS_PER_ITERATION)
    obs = np.random.default_rng(0).normal(size=(16, 2)).astype(np.float32)
    expected = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model.zip")

    loaded = META_ALGORITHMS[algo].load(tmp_path / "model.zip")
    assert type(loaded) is META_ALGORITHMS[algo]
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    assert loaded.fast_lr == model.fast_lr and loaded.inner_loss == "lvc"

    loaded.set_env(Navigation2DVecEnv(4))
    params = params_of(loaded)
    loaded.learn(STEPS_PER_ITERATION, reset_num_timesteps=False)
    assert loaded.num_timesteps == 2 * STEPS_PER_ITERATION
    assert not th.equal(params_of(loaded), params)


PREDICT_SCRIPT = """
import sys, numpy as np
from sb3_maml import META_ALGORITHMS, OFF_POLICY_META_ALGORITHMS
model = {**META_ALGORITHMS, **OFF_POLICY_META_ALGORITHMS}[sys.argv[4]].load(sys.argv[1])
obs = np.load(sys.argv[2])
np.save(sys.argv[3], model.predict(obs, deterministic=True)[0])
"""


@pytest.mark.slow
def test_a_loaded_model_predicts_identically_in_a_fresh_process(tmp_path, every_algo):
    algo = every_algo
    model = any_model(algo)
    model.learn(ONE_ITERATION[algo])
    obs = np.random.default_rng(0).normal(size=(16, 2)).astype(np.float32)
    expected = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model.zip")
    np.save(tmp_path / "obs.npy", obs)
    subprocess.run(
        [sys.executable, "-c", PREDICT_SCRIPT, str(tmp_path / "model.zip"), str(tmp_path / "obs.npy"),
         str(tmp_path / "act.npy"), algo],
        check=True, env=fresh_process_env(),
    )  # fmt: skip
    np.testing.assert_array_equal(np.load(tmp_path / "act.npy"), expected)


def test_a_save_removes_what_killed_saves_of_the_same_file_left(tmp_path, every_algo):
    stale = tmp_path / ".model.zip.abc123.tmp"
    other = tmp_path / ".other.zip.abc123.tmp"
    stale.write_bytes(b"partial")
    other.write_bytes(b"partial")
    any_model(every_algo).save(tmp_path / "model.zip")
    assert not stale.exists() and other.exists() and (tmp_path / "model.zip").is_file()


def test_a_save_keeps_the_temporary_of_another_live_save(tmp_path, every_algo):
    live = tmp_path / f".model.zip.{os.getppid()}.abc.tmp"  # the parent process: alive
    live.write_bytes(b"being written")
    any_model(every_algo).save(tmp_path / "model.zip")
    assert live.exists()


def test_learn_without_an_env_names_the_problem(tmp_path, every_algo):
    any_model(every_algo).save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="no env"):
        EVERY_ALGORITHM[every_algo].load(tmp_path / "m.zip").learn(ONE_ITERATION[every_algo])


# --- exact resume ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("algo", "kwargs"), RESUMES)
def test_two_iterations_saved_loaded_and_two_more_equal_four_straight(tmp_path, algo, kwargs):
    """Bit for bit, with the algorithm's state beyond the parameters (``Case.state``) equal too."""
    state = CASES[algo].state
    straight = tiny_model(algo, seed=3, **kwargs)
    straight.learn(n_meta_iterations=4)
    first = tiny_model(algo, seed=3, **kwargs)
    first.learn(n_meta_iterations=2)
    first.save(tmp_path / "half.zip")
    resumed = META_ALGORITHMS[algo].load(tmp_path / "half.zip", env=Navigation2DVecEnv(4))
    assert state(resumed) == state(first)
    resumed.learn(n_meta_iterations=2, reset_num_timesteps=False)
    assert th.equal(params_of(resumed), params_of(straight))
    assert state(resumed) == state(straight)
    assert resumed.num_timesteps == straight.num_timesteps == 4 * STEPS_PER_ITERATION


RESUME_SCRIPT = """
import sys
sys.path.insert(0, sys.argv[3])
import numpy as np
import meta_rl_envs.navigation as navigation
from sb3_maml import META_ALGORITHMS
navigation.GOAL_TOLERANCE = 0.0  # as full_length_episodes does here
model = META_ALGORITHMS[sys.argv[5]].load(sys.argv[1], env=navigation.Navigation2DVecEnv(4))
model.learn(int(sys.argv[4]), reset_num_timesteps=False)
np.save(sys.argv[2], model.policy.get_flat_actor_params().numpy())
"""


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "kwargs"), FRESH_RESUMES)
def test_resume_in_a_fresh_process_is_exact(tmp_path, algo, kwargs):
    """4 meta-iterations straight == 2, save, load in a fresh process, 2 more (reset_num_timesteps=False):
    the zip carries the generators (global and the env's), the value net's optimizer and the algorithm's
    own state (Meta-SGD's step sizes with their optimizer, ProMP's Adam and penalty)."""
    straight = tiny_model(algo, seed=3, **kwargs)
    straight.learn(4 * STEPS_PER_ITERATION)
    half = tiny_model(algo, seed=3, **kwargs)
    half.learn(2 * STEPS_PER_ITERATION)
    half.save(tmp_path / "half.zip")
    tests = str(Path(__file__).resolve().parent)
    more = str(2 * STEPS_PER_ITERATION)  # reset_num_timesteps=False: SB3 counts the budget on top
    half_zip, out = str(tmp_path / "half.zip"), str(tmp_path / "p.npy")
    subprocess.run(
        [sys.executable, "-c", RESUME_SCRIPT, half_zip, out, tests, more, algo],
        check=True,
        env=fresh_process_env(),
    )
    np.testing.assert_array_equal(np.load(out), params_of(straight).numpy())


def test_saving_a_loaded_model_before_it_trains_keeps_its_generators(tmp_path, algo):
    cls = META_ALGORITHMS[algo]
    straight = tiny_model(algo, seed=3)
    straight.learn(n_meta_iterations=3)
    half = tiny_model(algo, seed=3)
    half.learn(n_meta_iterations=1)
    half.save(tmp_path / "half.zip")
    loaded = cls.load(tmp_path / "half.zip", env=Navigation2DVecEnv(4))
    loaded.save(tmp_path / "copy.zip")  # before learning: the loaded generators are still pending
    copy = cls.load(tmp_path / "copy.zip", env=Navigation2DVecEnv(4))
    for model in (loaded, copy):
        model.learn(n_meta_iterations=2, reset_num_timesteps=False)
    assert th.equal(params_of(copy), params_of(straight))


def test_a_seed_given_to_load_starts_fresh_generators_and_the_zips_own_resumes(tmp_path, every_algo):
    """rl_zoo3's -i loads with --seed: another seed must give another run (the zip carries its generators)."""
    algo = every_algo
    model = any_model(algo, seed=3)
    model.save(tmp_path / "m.zip")
    n_envs = model.get_env().num_envs

    def trained(**kwargs) -> th.Tensor:
        model = EVERY_ALGORITHM[algo].load(tmp_path / "m.zip", env=Navigation2DVecEnv(n_envs), **kwargs)
        model.learn(ONE_ITERATION[algo])
        return all_params(model)

    resumed = trained()
    assert th.equal(trained(seed=3), resumed)
    assert th.equal(trained(seed=5), trained(seed=5))
    assert not th.equal(trained(seed=5), resumed)


def test_a_seed_set_after_construction_survives_save_and_load(tmp_path, every_algo):
    """set_random_seed(2) on a model built with seed=1: its training draws follow 2, also after a load."""
    algo = every_algo
    model = any_model(algo, seed=1)
    model.set_random_seed(2)
    model.save(tmp_path / "m.zip")
    n_envs = model.get_env().num_envs
    loaded = EVERY_ALGORITHM[algo].load(tmp_path / "m.zip", env=Navigation2DVecEnv(n_envs))
    model.learn(ONE_ITERATION[algo])
    loaded.learn(ONE_ITERATION[algo])
    np.testing.assert_array_equal(all_params(loaded).numpy(), all_params(model).numpy())
    other = any_model(algo, seed=1)
    other.learn(ONE_ITERATION[algo])
    assert not np.array_equal(all_params(other), all_params(model))


# --- callbacks -------------------------------------------------------------------------------------------


class CountingCallback(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.counts = dict(training_start=0, step=0, rollout_start=0, rollout_end=0, training_end=0)

    def _on_training_start(self) -> None:
        self.counts["training_start"] += 1

    def _on_step(self) -> bool:
        self.counts["step"] += 1
        assert "dones" in self.locals and "infos" in self.locals
        return True

    def _on_rollout_start(self) -> None:
        self.counts["rollout_start"] += 1

    def _on_rollout_end(self) -> None:
        self.counts["rollout_end"] += 1

    def _on_training_end(self) -> None:
        self.counts["training_end"] += 1


def test_callbacks_are_called_per_vector_step_and_per_meta_iteration(tmp_path, algo):
    model = tiny_model(algo)
    counter = CountingCallback()
    checkpoints = CheckpointCallback(save_freq=150, save_path=str(tmp_path), name_prefix=algo)
    model.learn(2 * STEPS_PER_ITERATION, callback=[counter, checkpoints])
    # No episode reaches its goal (``full_length_episodes``): every round is 100 vector steps of 4 envs.
    assert model.num_timesteps == 2 * STEPS_PER_ITERATION
    assert counter.counts == dict(training_start=1, step=400, rollout_start=2, rollout_end=2, training_end=1)
    assert len(list(tmp_path.glob(f"{algo}_*_steps.zip"))) == 400 // 150


def test_a_callback_returning_false_stops_training(every_algo):
    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 30

    model = any_model(every_algo)
    stop = Stop()
    model.learn(10 * ONE_ITERATION[every_algo], callback=stop)
    # Every env of the vector env steps 30 times (no episode ends that early), then nothing more.
    assert stop.n_calls == 30 and model.num_timesteps == 30 * model.get_env().num_envs


def test_stop_after_meta_iterations_ends_the_run_one_vector_step_into_the_next(algo):
    model = tiny_model(algo)
    rows = capture_logs(model)
    model.learn(10**9, callback=StopAfterMetaIterations(2))
    assert len(rows.rows) == 2 and model.meta_iterations_this_run == 2
    assert model.num_timesteps == 2 * STEPS_PER_ITERATION + 4  # the third iteration's first vector step


def test_meta_checkpoints_are_saved_between_meta_iterations_and_resume_exactly(tmp_path, algo):
    """save_freq=150 vector steps = 600 transitions: crossed during the first iteration (800 transitions),
    saved at the second's start, named by the transitions counted then; the second crossing (1600) has no
    next iteration to save at within this run."""
    model = tiny_model(algo, seed=3)
    checkpoints = MetaCheckpointCallback(save_freq=150, save_path=str(tmp_path), name_prefix=algo)
    model.learn(2 * STEPS_PER_ITERATION, callback=checkpoints)
    saved = sorted(path.name for path in tmp_path.glob(f"{algo}_*_steps.zip"))
    assert saved == [f"{algo}_{STEPS_PER_ITERATION}_steps.zip"]
    resumed = META_ALGORITHMS[algo].load(tmp_path / saved[0], env=Navigation2DVecEnv(4))
    resumed.learn(STEPS_PER_ITERATION, reset_num_timesteps=False)
    assert th.equal(params_of(resumed), params_of(model))


def test_progress_bar_and_stock_eval_callback_work(tmp_path, every_algo):
    from stable_baselines3.common.callbacks import EvalCallback

    n_envs = 4 if every_algo in META_ALGORITHMS else 2
    model = any_model(every_algo, env=DummyVecEnv([Navigation2DEnv] * n_envs))
    eval_cb = EvalCallback(
        DummyVecEnv([lambda: Monitor(Navigation2DEnv())]),
        n_eval_episodes=2,
        eval_freq=100,
        log_path=str(tmp_path),
        verbose=0,
    )
    model.learn(ONE_ITERATION[every_algo], callback=eval_cb, progress_bar=True)
    assert model.num_timesteps == ONE_ITERATION[every_algo]
    assert eval_cb.n_calls == ONE_ITERATION[every_algo] // n_envs  # every env steps at every call
    results = np.load(tmp_path / "evaluations.npz")
    assert results["results"].shape == (eval_cb.n_calls // 100, 2) and np.isfinite(results["results"]).all()
    assert np.isfinite(eval_cb.best_mean_reward)


def test_freed_memory_is_released_once_every_meta_iteration_by_its_callback(monkeypatch, algo):
    import sb3_maml.common.memory as memory

    assert isinstance(memory.release_freed_memory(), bool)
    calls = []
    monkeypatch.setattr(memory, "release_freed_memory", lambda: calls.append(1))
    tiny_model(algo).learn(2 * STEPS_PER_ITERATION)
    assert calls == []  # the core loop leaves the heap alone
    tiny_model(algo).learn(2 * STEPS_PER_ITERATION, callback=memory.ReleaseFreedMemory())
    assert len(calls) == 2


# --- seeding and determinism -----------------------------------------------------------------------------


def test_seeded_runs_are_identical_another_seed_another_and_training_changes_parameters(algo):
    # SB3 seeds the global RNGs at construction, so each model is built right before it learns.
    a = tiny_model(algo, seed=3)
    before = params_of(a)
    a.learn(STEPS_PER_ITERATION)
    b = tiny_model(algo, seed=3)
    b.learn(STEPS_PER_ITERATION)
    c = tiny_model(algo, seed=4)
    c.learn(STEPS_PER_ITERATION)
    assert th.equal(params_of(a), params_of(b))
    assert not th.equal(params_of(a), before)
    assert not th.equal(params_of(a), params_of(c))


def test_seeded_models_sample_the_same_tasks_before_learning(algo):
    a, b = tiny_model(algo, seed=7).sample_tasks(3), tiny_model(algo, seed=7).sample_tasks(3)
    np.testing.assert_array_equal([t["goal"] for t in a], [t["goal"] for t in b])
    c = tiny_model(algo, seed=8).sample_tasks(3)
    assert not np.array_equal([t["goal"] for t in a], [t["goal"] for t in c])
    # The same holds for adaptation: two fresh seeded models adapt identically.
    adapted = [tiny_model(algo, seed=7).adapt(a[0]).params for _ in range(2)]
    assert th.equal(*adapted)


class PlainNavigation2DEnv(Navigation2DEnv):
    """The point env declaring no batched VecEnv, as most env packages."""

    sb3_vec_env_cls = None


class BatchedNavigation2DEnv(Navigation2DEnv):
    """The point env declaring a batched VecEnv, as an env package would (``sb3_vec_env_cls``)."""

    sb3_vec_env_cls = staticmethod(lambda env_fns, **kwargs: Navigation2DVecEnv(len(env_fns)))


def register_point_ids() -> None:
    for name, entry_point in (
        ("PointPlain-v0", PlainNavigation2DEnv),
        ("PointBatched-v0", BatchedNavigation2DEnv),
    ):
        if name not in gym.registry:
            gym.register(name, entry_point=entry_point, max_episode_steps=HORIZON)


@pytest.mark.slow
def test_subprocess_sampling_through_vec_env_cls_gives_the_same_run(algo):
    """An env without a batched VecEnv samples in subprocesses with ``vec_env_cls=SubprocVecEnv``, and the
    run equals the in-process one (same seeds, same episodes)."""
    from functools import partial

    from stable_baselines3.common.vec_env import SubprocVecEnv

    register_point_ids()
    params = []
    for vec_env_cls in (DummyVecEnv, partial(SubprocVecEnv, start_method="fork")):
        model = tiny_model(algo, seed=5, env="PointPlain-v0", vec_env_cls=vec_env_cls)
        model.learn(1)
        params.append(params_of(model))
        model.env.close()
    assert th.equal(params[0], params[1])


# --- learning budgets and learning twice -----------------------------------------------------------------


def test_learning_twice_resets_the_count_unless_told_to_continue(every_algo):
    budget = ONE_ITERATION[every_algo]
    model = any_model(every_algo)
    rows = capture_logs(model)
    model.learn(budget)
    first = all_params(model)
    model.learn(budget)  # a new run from the trained parameters: the count starts again
    assert model.num_timesteps == budget and not th.equal(all_params(model), first)
    model.learn(budget, reset_num_timesteps=False)  # the budget on top of the count
    assert model.num_timesteps == 2 * budget
    # One row per iteration, each with the count so far: the first and second runs end at the budget (the
    # off-policy ones' second run, its buffers filled, has no initial steps: two iterations).
    totals = [row["time/total_timesteps"] for row in rows.rows]
    assert totals[0] == budget and totals[-1] == 2 * budget and totals.count(budget) == 2
    if every_algo in META_ALGORITHMS:
        assert model.meta_iterations_this_run == 2
        assert totals == [budget] * 2 + [2 * budget]


def test_learn_takes_a_budget_in_meta_iterations_and_runs_the_papers_200_with_none(monkeypatch, algo):
    import sb3_maml.common.meta_algorithm as meta_algorithm

    model = tiny_model(algo, fast_lr=lambda progress: 0.1 * progress)
    rows = capture_logs(model)  # one row per meta-iteration
    model.learn(n_meta_iterations=3)
    assert len(rows.rows) == 3 and model.inner_loop().fast_lr == pytest.approx(0.0)  # schedule at its end
    model.learn(n_meta_iterations=2, reset_num_timesteps=False)  # counted from where it stands
    assert len(rows.rows) == 5
    monkeypatch.setattr(meta_algorithm, "PAPER_META_ITERATIONS", 4)
    fresh = tiny_model(algo)
    rows = capture_logs(fresh)
    fresh.learn()  # no budget: the paper's meta-iterations
    assert len(rows.rows) == 4
    both = tiny_model(algo)
    rows = capture_logs(both)
    both.learn(STEPS_PER_ITERATION, n_meta_iterations=50)  # whichever budget ends first
    assert len(rows.rows) == 1
    with pytest.raises(ValueError, match="n_meta_iterations"):
        tiny_model(algo).learn(n_meta_iterations=0)
    with pytest.raises(TypeError, match="n_meta_iterations"):
        tiny_model(algo).learn(n_meta_iterations=2.5)


def test_works_with_a_plain_gym_env_and_dummy_vec_env_and_schedules(algo):
    # One env: episodes in several rounds; a callable fast_lr (as rl_zoo3 passes) and 2 inner steps.
    model = tiny_model(algo, env=Navigation2DEnv(), num_inner_steps=2, fast_lr=lambda p: 0.1 * p)
    model.learn(1)
    assert model.num_timesteps == 3 * 2 * 2 * HORIZON
    model = tiny_model(algo, env=DummyVecEnv([Navigation2DEnv] * 3))
    model.learn(1)
    # 4 jobs on 3 envs (2 rounds), inner and validation: 8 point-nav episodes of 100 steps (none reaches
    # the goal), counted as real transitions, without the second round's 2 idle slots.
    assert model.num_timesteps == 2 * 4 * HORIZON


def test_an_id_gets_the_meta_batch_of_its_declared_batched_vec_env_else_fast_batch_size_copies(algo):
    cls = META_ALGORITHMS[algo]
    register_point_ids()
    plain = cls("MlpPolicy", "PointPlain-v0", meta_batch_size=3, fast_batch_size=2)
    assert isinstance(plain.env, DummyVecEnv) and plain.env.num_envs == 2
    batched = cls("MlpPolicy", "PointBatched-v0", meta_batch_size=3, fast_batch_size=2)
    assert isinstance(batched.env, Navigation2DVecEnv) and batched.env.num_envs == 6
    # vec_env_cls overrides the declared one; env_kwargs reach gym.make.
    chosen = cls("MlpPolicy", "PointBatched-v0", fast_batch_size=2, vec_env_cls=DummyVecEnv,
                 env_kwargs={"max_episode_steps": 7})  # fmt: skip
    assert isinstance(chosen.env, DummyVecEnv) and chosen.env.num_envs == 2
    assert chosen.env.envs[0].spec.max_episode_steps == 7
    with pytest.raises(ValueError, match="env id only"):
        cls("MlpPolicy", Navigation2DVecEnv(2), env_kwargs={"max_episode_steps": 7})
    with pytest.raises(TypeError, match="env_kwargs must be a dict"):
        cls("MlpPolicy", "PointPlain-v0", env_kwargs=[("max_episode_steps", 7)])


class TaskWrapper(gym.Wrapper):
    """Adds the task API to an env without one: the usual way to adapt a third-party env."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._point = Navigation2DEnv()

    def sample_tasks(self, n: int) -> list:
        return self._point.sample_tasks(n)

    def reset_task(self, task) -> None:
        self.env.unwrapped.reset_task(task)


def test_a_wrapper_that_adds_the_task_api_is_accepted_as_an_env_and_inside_a_vec_env(algo):
    cls = META_ALGORITHMS[algo]
    model = cls("MlpPolicy", TaskWrapper(Navigation2DEnv()), meta_batch_size=2, fast_batch_size=2, seed=0)
    model.learn(1)
    cls(
        "MlpPolicy",
        DummyVecEnv([lambda: TaskWrapper(Navigation2DEnv())]),
        meta_batch_size=2,
        fast_batch_size=2,
    )


# --- bad input -------------------------------------------------------------------------------------------


class NoTaskEnv(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)


class DiscreteTaskEnv(Navigation2DEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = gym.spaces.Discrete(3)


def test_bad_envs_raise_clear_errors(algo):
    cls = META_ALGORITHMS[algo]
    with pytest.raises(ValueError, match="sample_tasks"):
        cls("MlpPolicy", NoTaskEnv())
    with pytest.raises(ValueError, match="sample_tasks"):
        cls("MlpPolicy", DummyVecEnv([NoTaskEnv]))
    with pytest.raises(TypeError, match="Box"):
        cls("MlpPolicy", DiscreteTaskEnv())
    with pytest.raises(TypeError, match="env"):
        cls("MlpPolicy", 42)
    with pytest.raises(ValueError, match="inner_loss"):
        cls("MlpPolicy", Navigation2DEnv(), inner_loss="dice")
    with pytest.raises(ValueError, match="num_inner_steps"):
        cls("MlpPolicy", Navigation2DEnv(), num_inner_steps=-1)


class WideObsEnv(Navigation2DEnv):
    def __init__(self) -> None:
        super().__init__()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)


class DiscreteObsEnv(Navigation2DEnv):
    def __init__(self) -> None:
        super().__init__()
        self.observation_space = gym.spaces.Discrete(4)


class WideActionEnv(Navigation2DEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)


def test_observation_space_must_be_a_box_and_match_the_model(algo):
    from sb3_maml import evaluate_adaptation

    with pytest.raises(TypeError, match="observation space"):
        tiny_model(algo, env=DiscreteObsEnv())
    model = tiny_model(algo)
    task = model.sample_tasks(1)[0]
    for env_class, name in ((WideObsEnv, "observation_space"), (WideActionEnv, "action_space")):
        env = env_class()
        env.reset_task(task)
        with pytest.raises(ValueError, match=name):
            model.adapt(env)
        with pytest.raises(ValueError, match=name):
            evaluate_adaptation(model, [task], env=env_class())


class NeverEndingEnv(Navigation2DEnv):
    """Claims a 20-step limit in its spec but never ends an episode (no TimeLimit)."""

    def __init__(self) -> None:
        super().__init__()
        self.spec = gym.envs.registration.EnvSpec("NeverEnding-v0", max_episode_steps=20)

    def step(self, action):
        obs, reward, *_ = super().step(action)
        return obs, reward, False, False, {}


def test_sampling_an_env_that_never_ends_raises_instead_of_hanging(algo):
    from sb3_maml.common.sampler import DEFAULT_MAX_EPISODE_STEPS, episode_step_limit

    assert episode_step_limit(Navigation2DVecEnv(2)) == DEFAULT_MAX_EPISODE_STEPS
    model = tiny_model(algo, env=DummyVecEnv([NeverEndingEnv] * 2))
    with pytest.raises(ValueError, match="never ended an episode within 20 steps"):
        model.learn(1)
    model = tiny_model(algo, env=NeverEndingEnv())  # wrapped by SB3 (Monitor, DummyVecEnv)
    with pytest.raises(ValueError, match="never ended"):
        model.learn(1)


def test_bad_numbers_and_budgets_raise_clear_errors(algo):
    """The arguments every meta-algorithm shares; each algorithm's own are checked in its file."""
    cls = META_ALGORITHMS[algo]
    for name, value in [("fast_lr", float("inf")), ("fast_lr", 0.0), ("gamma", float("nan"))]:
        with pytest.raises(ValueError, match=name):
            cls("MlpPolicy", Navigation2DEnv(), **{name: value})
    model = tiny_model(algo)
    for budget in (0, -5, float("inf")):
        with pytest.raises(ValueError, match="total_timesteps"):
            model.learn(budget)
    with pytest.raises(TypeError, match="total_timesteps"):
        model.learn("100")
    assert model.num_timesteps == 0


def test_hyperparameters_accept_numpy_reals_but_not_bools(algo):
    model = tiny_model(algo, gamma=np.float32(0.99), fast_lr=np.float32(0.1))
    assert type(model.gamma) is float and type(model.fast_lr) is float
    model.learn(1)
    with pytest.raises(ValueError, match="gamma"):
        tiny_model(algo, gamma=True)
    with pytest.raises(ValueError, match="fast_lr"):
        tiny_model(algo, fast_lr=np.bool_(True))


def test_load_errors_name_the_file(tmp_path, every_algo):
    cls = EVERY_ALGORITHM[every_algo]
    with pytest.raises(FileNotFoundError, match=r"nope\.zip \(nor"):
        cls.load(tmp_path / "nope.zip")
    empty = tmp_path / "empty.zip"
    with zipfile.ZipFile(empty, "w") as archive:
        archive.writestr("other.txt", "not a model")
    with pytest.raises(ValueError, match="empty.zip is not an SB3 checkpoint"):
        cls.load(empty)
    truncated = tmp_path / "truncated.zip"
    any_model(every_algo).save(tmp_path / "whole.zip")
    truncated.write_bytes((tmp_path / "whole.zip").read_bytes()[:3000])
    with pytest.raises(ValueError, match="truncated.zip is corrupt or truncated"):
        cls.load(truncated)


class _Touch:
    """A pickle that creates a file when unpickled: what a stranger's zip could do."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_load_untrusted_unpickles_nothing_and_loads_the_same_policy(tmp_path, every_algo):
    import base64
    import json

    import cloudpickle

    algo = every_algo
    cls = EVERY_ALGORITHM[algo]
    kwargs = CASES[algo].kwargs if algo in CASES else OFF_POLICY_TINY[algo]
    model = any_model(algo, policy_kwargs={**kwargs.get("policy_kwargs", TINY["policy_kwargs"]),
                                           "activation_fn": th.nn.Tanh})  # fmt: skip
    model.learn(ONE_ITERATION[algo])
    model.save(tmp_path / "good.zip")
    n_envs = model.get_env().num_envs
    marker = tmp_path / "pwned"
    with zipfile.ZipFile(tmp_path / "good.zip") as source:
        entries = {name: source.read(name) for name in source.namelist()}
    data = json.loads(entries["data"])
    evil = base64.b64encode(cloudpickle.dumps(_Touch(str(marker)))).decode()
    serialized = [key for key, value in data.items() if isinstance(value, dict) and ":serialized:" in value]
    assert {"lr_schedule", "policy_kwargs"} <= set(serialized)
    for key in serialized:  # every pickled field of the zip runs the stranger's code
        data[key][":serialized:"] = evil
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "evil.zip", "w") as target:
        for name, content in entries.items():
            target.writestr(name, content)

    safe = cls.load_untrusted(tmp_path / "evil.zip", env=Navigation2DVecEnv(n_envs))
    assert type(safe) is cls and not marker.exists()
    obs = np.random.default_rng(1).normal(size=(8, 2)).astype(np.float32)
    np.testing.assert_array_equal(
        safe.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    th.testing.assert_close(all_params(safe), all_params(model), rtol=0, atol=0)
    assert safe.policy_kwargs["activation_fn"] is th.nn.Tanh and safe.gamma == model.gamma
    safe.learn(ONE_ITERATION[algo])  # and it trains
    with pytest.raises(TypeError):  # the unpickled fields are None here, after the code ran
        cls.load(tmp_path / "evil.zip")
    assert marker.exists()  # the ordinary load ran the stranger's code: the reason for load_untrusted


# --- non-finite data -------------------------------------------------------------------------------------


class NaNRewardInEnvZero(VecEnvWrapper):
    """Makes the reward of sub-env 0 NaN at the 4th step of each of its episodes: one corrupt episode per
    sampling round (``corrupted`` counts them), all other episodes clean."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self.t = 0
        self.corrupted = 0

    def reset(self):
        self.t = 0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        rewards = rewards.astype(np.float32)
        if self.t == 3:
            rewards[0] = np.nan
            self.corrupted += 1
        self.t = 0 if dones[0] else self.t + 1
        return obs, rewards, dones, infos


def test_non_finite_rewards_drop_their_episodes_count_them_and_training_goes_on(algo):
    env = NaNRewardInEnvZero(Navigation2DVecEnv(4))
    model = tiny_model(algo, env=env)
    rows = capture_logs(model)
    params = params_of(model)
    with pytest.warns(UserWarning, match="non-finite rewards or observations"):
        model.learn(n_meta_iterations=2)
    assert env.corrupted == 4  # (inner + validation round) x 2 iterations
    assert [row["rollout/nonfinite_episodes"] for row in rows.rows] == [2, 2]
    assert [row["train/nonfinite"] for row in rows.rows] == [0, 0]
    assert all(np.isfinite(row["rollout/ep_rew_mean"]) for row in rows.rows)
    after = params_of(model)
    assert th.isfinite(after).all() and not th.equal(after, params)


def test_a_clean_step_logs_nonfinite_zero(tmp_path, algo):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = tiny_model(algo, tensorboard_log=str(tmp_path))
    model.learn(STEPS_PER_ITERATION, tb_log_name="run")
    (run_dir,) = tmp_path.iterdir()
    events = EventAccumulator(str(run_dir)).Reload()
    assert [e.value for e in events.Scalars("train/nonfinite")] == [0.0]
    assert [e.value for e in events.Scalars("rollout/nonfinite_episodes")] == [0.0]
