"""MAML as an SB3 algorithm: callbacks, logger, save/load, seeding, env checks, adaptation."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from float_tolerance import ACTION_ATOL
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from carml_tools.log_rows import capture_logs
from meta_rl_envs.navigation import HORIZON, Navigation2DEnv, Navigation2DVecEnv
from sb3_maml import MAML, AdaptedPolicy, evaluate_adaptation
from sb3_maml.common.adaptation import adaptation_path
from sb3_maml.common.evaluation import Z95

TINY = dict(meta_batch_size=2, fast_batch_size=2, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))
STEPS_PER_ITERATION = 2 * 4 * HORIZON  # (inner + validation) x 4 envs x 100 steps


@pytest.fixture(autouse=True)
def full_length_episodes(monkeypatch):
    """Point episodes that never reach their goal (a random walk does now and then), so the tests here
    can count transitions: every episode is the horizon long."""
    monkeypatch.setattr("meta_rl_envs.navigation.GOAL_TOLERANCE", 0.0)


def tiny_model(seed: int = 0, **kwargs) -> MAML:
    return MAML("MlpPolicy", Navigation2DVecEnv(4), seed=seed, **{**TINY, **kwargs})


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


def test_callbacks_are_called_per_vector_step_and_per_meta_iteration(tmp_path):
    model = tiny_model()
    counter = CountingCallback()
    checkpoints = CheckpointCallback(save_freq=150, save_path=str(tmp_path), name_prefix="maml")
    model.learn(2 * STEPS_PER_ITERATION, callback=[counter, checkpoints])
    # No episode reaches its goal (``full_length_episodes``): every round is 100 vector steps of 4 envs.
    assert model.num_timesteps == 2 * STEPS_PER_ITERATION
    assert counter.counts == dict(training_start=1, step=400, rollout_start=2, rollout_end=2, training_end=1)
    assert len(list(tmp_path.glob("maml_*_steps.zip"))) == 400 // 150


def test_a_callback_returning_false_stops_training():
    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 30

    model = tiny_model()
    model.learn(10 * STEPS_PER_ITERATION, callback=Stop())
    assert model.num_timesteps == 30 * 4


def test_tensorboard_tags_are_written(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = tiny_model(tensorboard_log=str(tmp_path))
    model.learn(STEPS_PER_ITERATION, tb_log_name="run")
    (run_dir,) = tmp_path.iterdir()
    tags = set(EventAccumulator(str(run_dir)).Reload().Tags()["scalars"])
    expected = {
        "rollout/ep_rew_mean", "meta/return_before", "meta/return_after", "meta/success_before",
        "meta/success_after", "train/kl", "train/surrogate_before", "train/surrogate_after",
        "train/line_search_steps", "train/step_accepted", "time/sample_s", "time/inner_s",
        "time/outer_s", "time/fps",
    }  # fmt: skip
    assert expected <= tags


def test_seeded_runs_are_identical_and_training_changes_parameters():
    # SB3 seeds the global RNGs at construction, so each model is built right before it learns.
    a = tiny_model(seed=3)
    before = a.policy.get_flat_actor_params()
    a.learn(STEPS_PER_ITERATION)
    b = tiny_model(seed=3)
    b.learn(STEPS_PER_ITERATION)
    assert th.equal(a.policy.get_flat_actor_params(), b.policy.get_flat_actor_params())
    assert not th.equal(a.policy.get_flat_actor_params(), before)


PREDICT_SCRIPT = """
import sys, numpy as np
from sb3_maml import MAML
model = MAML.load(sys.argv[1])
obs = np.load(sys.argv[2])
np.save(sys.argv[3], model.predict(obs, deterministic=True)[0])
"""


def test_save_load_predicts_identically_in_this_and_a_fresh_process_and_learning_continues(tmp_path):
    model = tiny_model()
    model.learn(STEPS_PER_ITERATION)
    obs = np.random.default_rng(0).normal(size=(16, 2)).astype(np.float32)
    expected = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "maml.zip")

    loaded = MAML.load(tmp_path / "maml.zip")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    assert loaded.fast_lr == model.fast_lr and loaded.inner_loss == "lvc"

    np.save(tmp_path / "obs.npy", obs)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    subprocess.run(
        [sys.executable, "-c", PREDICT_SCRIPT, str(tmp_path / "maml.zip"), str(tmp_path / "obs.npy"),
         str(tmp_path / "act.npy")],
        check=True, env=env,
    )  # fmt: skip
    np.testing.assert_array_equal(np.load(tmp_path / "act.npy"), expected)

    loaded.set_env(Navigation2DVecEnv(4))
    params = loaded.policy.get_flat_actor_params()
    loaded.learn(STEPS_PER_ITERATION, reset_num_timesteps=False)
    assert loaded.num_timesteps == 2 * STEPS_PER_ITERATION
    assert not th.equal(loaded.policy.get_flat_actor_params(), params)


def test_a_seed_set_after_construction_survives_save_and_load(tmp_path):
    """set_random_seed(2) on a model built with seed=1: its training draws follow 2, also after a load."""
    model = tiny_model(seed=1)
    model.set_random_seed(2)
    model.save(tmp_path / "m.zip")
    loaded = MAML.load(tmp_path / "m.zip", env=Navigation2DVecEnv(4))
    model.learn(n_meta_iterations=1)
    loaded.learn(n_meta_iterations=1)
    np.testing.assert_array_equal(
        loaded.policy.get_flat_actor_params().numpy(), model.policy.get_flat_actor_params().numpy()
    )
    other = tiny_model(seed=1)
    other.learn(n_meta_iterations=1)
    assert not np.array_equal(other.policy.get_flat_actor_params(), model.policy.get_flat_actor_params())


RESUME_SCRIPT = """
import sys
sys.path.insert(0, sys.argv[3])
import numpy as np
import meta_rl_envs.navigation as navigation
from sb3_maml import MAML
navigation.GOAL_TOLERANCE = 0.0  # as full_length_episodes does here
model = MAML.load(sys.argv[1], env=navigation.Navigation2DVecEnv(4))
model.learn(int(sys.argv[4]), reset_num_timesteps=False)
np.save(sys.argv[2], model.policy.get_flat_actor_params().numpy())
"""


@pytest.mark.parametrize(
    ("baseline", "learn_fast_lr"), [("linear", False), ("value_net", False), ("linear", True)]
)
def test_resume_in_a_fresh_process_is_exact(tmp_path, baseline, learn_fast_lr):
    """4 meta-iterations straight == 2, save, load in a fresh process, 2 more (reset_num_timesteps=False):
    the zip carries the generators (global and the env's), the value net's optimizer and Meta-SGD's step
    sizes with their optimizer."""
    kwargs = dict(
        baseline=baseline, learn_fast_lr=learn_fast_lr, policy_kwargs=dict(net_arch=dict(pi=[16], vf=[16]))
    )
    straight = tiny_model(seed=3, **kwargs)
    straight.learn(4 * STEPS_PER_ITERATION)
    half = tiny_model(seed=3, **kwargs)
    half.learn(2 * STEPS_PER_ITERATION)
    half.save(tmp_path / "half.zip")
    tests = str(Path(__file__).resolve().parent)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    more = str(2 * STEPS_PER_ITERATION)  # reset_num_timesteps=False: SB3 counts the budget on top
    half_zip, out = str(tmp_path / "half.zip"), str(tmp_path / "p.npy")
    subprocess.run([sys.executable, "-c", RESUME_SCRIPT, half_zip, out, tests, more], check=True, env=env)
    expected = straight.policy.get_flat_actor_params().numpy()
    np.testing.assert_array_equal(np.load(out), expected)


def test_meta_sgd_learns_per_parameter_step_sizes_that_adapt_and_load(tmp_path):
    model = tiny_model(seed=0, learn_fast_lr=True, fast_lr=0.1, fast_lr_learning_rate=0.05)
    start = model.policy.log_fast_lr.detach().exp().clone()
    assert th.allclose(start, th.full_like(start, 0.1))
    assert th.equal(model.inner_loop().fast_lr, start)  # what training and adaptation step with
    logs = capture_logs(model)
    model.learn(3 * STEPS_PER_ITERATION)
    alpha = model.policy.log_fast_lr.detach().exp()
    assert alpha.shape == model.policy.get_flat_actor_params().shape
    ratio = alpha / start
    # Adam's steps: different per parameter, each within about 5 % per iteration.
    assert (
        ratio.std() > 0 and ratio.max() <= np.exp(3 * 0.05) + 1e-6 and ratio.min() >= np.exp(-3 * 0.05) - 1e-6
    )
    assert logs.rows[-1]["train/fast_lr_mean"] == pytest.approx(float(alpha.mean()))
    assert logs.rows[-1]["train/fast_lr_min"] == pytest.approx(float(alpha.min()))
    task = model.sample_tasks(1)[0]
    model.save(tmp_path / "sgd.zip")
    loaded = MAML.load(tmp_path / "sgd.zip", env=Navigation2DVecEnv(4))
    assert loaded.learn_fast_lr and th.equal(loaded.policy.log_fast_lr, model.policy.log_fast_lr)
    # Test-time adaptation steps each parameter by its own learned size: theta - alpha * g.
    from sb3_maml.common.adaptation import adaptation_path

    path = list(adaptation_path(loaded, loaded.get_env(), [task], 1, sample_last=False))
    (_, theta, episodes), (_, adapted, _) = path
    batch = loaded.process_episodes(episodes)
    gradient = loaded.inner_loop().step(theta, batch).gradient
    th.testing.assert_close(adapted, theta - alpha * gradient)
    assert not th.allclose(adapted, theta - alpha.mean() * gradient)
    with pytest.raises(ValueError, match="learn_fast_lr needs a float fast_lr"):
        tiny_model(learn_fast_lr=True, fast_lr=lambda progress: 0.1 * progress)
    with pytest.raises(ValueError, match="fast_lr_learning_rate"):
        tiny_model(learn_fast_lr=True, fast_lr_learning_rate=0.0)
    with pytest.raises(TypeError, match="learn_fast_lr"):
        tiny_model(learn_fast_lr="yes")
    with pytest.raises(ValueError, match="num_inner_steps >= 1"):
        tiny_model(learn_fast_lr=True, num_inner_steps=0)


def test_zips_load_across_learn_fast_lr_both_ways(tmp_path):
    sgd, plain = tiny_model(seed=0, learn_fast_lr=True), tiny_model(seed=1)  # other weights
    assert not th.allclose(sgd.policy.get_flat_actor_params(), plain.policy.get_flat_actor_params())
    sgd.save(tmp_path / "sgd.zip")
    plain.save(tmp_path / "plain.zip")
    with pytest.warns(UserWarning, match="per-parameter step sizes .* are dropped"):
        dropped = MAML.load(tmp_path / "sgd.zip", env=Navigation2DVecEnv(4), learn_fast_lr=False)
    assert not hasattr(dropped.policy, "log_fast_lr")
    th.testing.assert_close(dropped.policy.get_flat_actor_params(), sgd.policy.get_flat_actor_params())
    started = MAML.load(tmp_path / "plain.zip", env=Navigation2DVecEnv(4), learn_fast_lr=True)
    assert th.allclose(
        started.policy.log_fast_lr.exp(), th.full_like(started.policy.log_fast_lr, plain.fast_lr)
    )
    sgd.set_parameters(str(tmp_path / "plain.zip"))  # a path goes through the same shims as a dict
    th.testing.assert_close(sgd.policy.get_flat_actor_params(), plain.policy.get_flat_actor_params())


def test_a_seed_given_to_load_starts_fresh_generators_and_the_zips_own_resumes(tmp_path):
    """rl_zoo3's -i loads with --seed: another seed must give another run (the zip carries its generators)."""
    tiny_model(seed=3).save(tmp_path / "m.zip")

    def trained(**kwargs) -> th.Tensor:
        model = MAML.load(tmp_path / "m.zip", env=Navigation2DVecEnv(4), **kwargs)
        model.learn(STEPS_PER_ITERATION)
        return model.policy.get_flat_actor_params()

    resumed = trained()
    assert th.equal(trained(seed=3), resumed)
    assert th.equal(trained(seed=5), trained(seed=5))
    assert not th.equal(trained(seed=5), resumed)


def test_a_save_removes_what_killed_saves_of_the_same_file_left(tmp_path):
    stale = tmp_path / ".maml.zip.abc123.tmp"
    other = tmp_path / ".other.zip.abc123.tmp"
    stale.write_bytes(b"partial")
    other.write_bytes(b"partial")
    tiny_model().save(tmp_path / "maml.zip")
    assert not stale.exists() and other.exists() and (tmp_path / "maml.zip").is_file()


class NoTaskEnv(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)


class DiscreteTaskEnv(Navigation2DEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = gym.spaces.Discrete(3)


def test_bad_envs_raise_clear_errors():
    with pytest.raises(ValueError, match="sample_tasks"):
        MAML("MlpPolicy", NoTaskEnv())
    with pytest.raises(ValueError, match="sample_tasks"):
        MAML("MlpPolicy", DummyVecEnv([NoTaskEnv]))
    with pytest.raises(TypeError, match="Box"):
        MAML("MlpPolicy", DiscreteTaskEnv())
    with pytest.raises(TypeError, match="env"):
        MAML("MlpPolicy", 42)
    with pytest.raises(ValueError, match="inner_loss"):
        MAML("MlpPolicy", Navigation2DEnv(), inner_loss="dice")
    with pytest.raises(ValueError, match="num_inner_steps"):
        MAML("MlpPolicy", Navigation2DEnv(), num_inner_steps=-1)


def test_works_with_a_plain_gym_env_and_dummy_vec_env_and_schedules():
    # One env: episodes in several rounds; a callable fast_lr (as rl_zoo3 passes) and 2 inner steps.
    model = MAML("MlpPolicy", Navigation2DEnv(), seed=0, num_inner_steps=2, fast_lr=lambda p: 0.1 * p, **TINY)
    model.learn(1)
    assert model.num_timesteps == 3 * 2 * 2 * HORIZON
    model = MAML("MlpPolicy", DummyVecEnv([Navigation2DEnv] * 3), seed=0, **TINY)
    model.learn(1)
    # 4 jobs on 3 envs (2 rounds), inner and validation: 8 point-nav episodes of 100 steps (none reaches
    # the goal), counted as real transitions, without the second round's 2 idle slots.
    assert model.num_timesteps == 2 * 4 * HORIZON


def test_no_inner_step_trains_the_meta_policy_on_one_batch_per_iteration():
    # The pretrained baseline: one sampling round per iteration, before = after, a TRPO step that moves
    # the parameters, and adaptation at test time by the same inner step.
    model = tiny_model(num_inner_steps=0)
    params = model.policy.get_flat_actor_params()
    model.learn(1)
    assert model.num_timesteps == STEPS_PER_ITERATION // 2
    assert model.logger.name_to_value["meta/return_before"] == model.logger.name_to_value["meta/return_after"]
    assert not th.equal(model.policy.get_flat_actor_params(), params)
    adapted = model.adapt(model.sample_tasks(1)[0], num_steps=1)
    assert not th.equal(adapted.params, model.policy.get_flat_actor_params())


def test_adapt_changes_the_policy_but_not_the_model():
    model = tiny_model()
    params, steps = model.policy.get_flat_actor_params(), model.num_timesteps
    task = model.sample_tasks(1)[0]
    adapted = model.adapt(task)
    assert isinstance(adapted, AdaptedPolicy)
    assert th.equal(model.policy.get_flat_actor_params(), params) and model.num_timesteps == steps
    assert not th.equal(adapted.params, params)
    obs = np.zeros(2, np.float32)
    action, state = adapted.predict(obs, deterministic=True)
    assert action.shape == (2,) and state is None
    np.testing.assert_array_equal(model.adapt(task, num_steps=0).predict(obs, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])  # fmt: skip
    single = Navigation2DEnv()
    single.reset_task(task)
    assert not th.equal(model.adapt(single, n_episodes=3).params, params)


def test_evaluate_adaptation_reports_per_step_count():
    model = tiny_model()
    tasks = model.sample_tasks(3)
    result = evaluate_adaptation(model, tasks, num_steps=(0, 2), n_episodes=2)
    assert set(result) == {0, 2}
    for row in result.values():
        assert row["n_episodes"] == 6 and np.isfinite(row["mean_return"]) and 0 <= row["success_rate"] <= 1
        assert np.isnan(row["collision_rate"])  # the point env has no collisions
    # The interval counts the task as the unit: the per-task means of the same episodes (same seed).
    model = tiny_model()
    path = adaptation_path(model, model.evaluation_env(None), tasks, 2, 2, None)
    for k, _, episodes in (step for step in path if step[0] in result):
        task_means = episodes.returns.astype(np.float64).mean(axis=1)
        half = Z95 * np.std(task_means, ddof=1) / np.sqrt(3)
        assert result[k]["return_low"] == pytest.approx(task_means.mean() - half, rel=1e-9)
        assert result[k]["return_high"] == pytest.approx(task_means.mean() + half, rel=1e-9)
        assert result[k]["mean_return"] == pytest.approx(task_means.mean(), rel=1e-9)


class NaNValidationMAML(MAML):
    """Poisons the advantages of every validation batch."""

    def process_episodes(self, episodes, valid=False):
        batch = super().process_episodes(episodes, valid)
        if valid:
            batch.advantages = batch.advantages * float("nan")
        return batch


def test_a_nan_meta_loss_is_rejected_logged_and_leaves_parameters_unchanged():
    model = NaNValidationMAML("MlpPolicy", Navigation2DVecEnv(4), seed=0, **TINY)
    capture = capture_logs(model)
    params = model.policy.get_flat_actor_params()
    with pytest.warns(UserWarning, match="rejected"):
        model.learn(STEPS_PER_ITERATION)
    assert th.equal(model.policy.get_flat_actor_params(), params)
    assert capture.rows[-1]["train/step_accepted"] == 0
    assert capture.rows[-1]["train/nonfinite"] == 1
    assert "non-finite" in capture.rows[-1]["train/rejected_because"]


@pytest.mark.parametrize(("first_order", "inner_loss"), [(True, "lvc"), (False, "reinforce")])
def test_first_order_and_reinforce_variants_train(first_order, inner_loss):
    model = tiny_model(first_order=first_order, inner_loss=inner_loss)
    params = model.policy.get_flat_actor_params()
    model.learn(STEPS_PER_ITERATION)
    assert not th.equal(model.policy.get_flat_actor_params(), params)


def test_cg_subsample_is_validated_saved_and_trains(tmp_path):
    with pytest.raises(ValueError, match="cg_subsample"):
        tiny_model(cg_subsample=0.0)
    model = tiny_model(cg_subsample=0.5)
    params = model.policy.get_flat_actor_params()
    model.learn(n_meta_iterations=3)  # (a step on 4 episodes, curvature on 2, may be rejected now and then)
    assert not th.equal(model.policy.get_flat_actor_params(), params)
    twin = tiny_model(cg_subsample=0.5).learn(n_meta_iterations=3)  # seeded: identical
    assert th.equal(twin.policy.get_flat_actor_params(), model.policy.get_flat_actor_params())
    model.save(tmp_path / "maml.zip")
    assert MAML.load(tmp_path / "maml.zip").cg_subsample == 0.5


def test_curvature_dtype_is_validated_saved_and_trains(tmp_path):
    for bad in ("int32", "no_such_dtype", 3):
        with pytest.raises(ValueError, match="curvature_dtype"):
            tiny_model(curvature_dtype=bad)
    with pytest.raises(ValueError, match="closed-form derivatives"):
        tiny_model(curvature_dtype="bfloat16", policy_kwargs=dict(activation_fn=th.nn.ELU))
    model = tiny_model(curvature_dtype=th.bfloat16)
    assert model.curvature_dtype == "bfloat16"
    params = model.policy.get_flat_actor_params()
    model.learn(STEPS_PER_ITERATION)
    assert not th.equal(model.policy.get_flat_actor_params(), params)
    model.save(tmp_path / "maml.zip")
    assert MAML.load(tmp_path / "maml.zip").curvature_dtype == "bfloat16"
    # Keyword overrides at load time are validated and normalized too (SB3 sets them directly).
    assert MAML.load(tmp_path / "maml.zip", curvature_dtype=th.float32).curvature_dtype == "float32"
    with pytest.raises(ValueError, match="curvature_dtype"):
        MAML.load(tmp_path / "maml.zip", curvature_dtype="bf16")


def test_freed_memory_is_released_once_every_meta_iteration_by_its_callback(monkeypatch):
    import sb3_maml.common.memory as memory

    assert isinstance(memory.release_freed_memory(), bool)
    calls = []
    monkeypatch.setattr(memory, "release_freed_memory", lambda: calls.append(1))
    tiny_model().learn(2 * STEPS_PER_ITERATION)
    assert calls == []  # the core loop leaves the heap alone
    tiny_model().learn(2 * STEPS_PER_ITERATION, callback=memory.ReleaseFreedMemory())
    assert len(calls) == 2


class ThreadsSeen(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.threads: set[int] = set()

    def _on_step(self) -> bool:
        self.threads.add(th.get_num_threads())
        return True


def test_torch_threads_is_validated_applied_during_learn_and_restored():
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="torch_threads"):
            tiny_model(torch_threads=bad)
    before = th.get_num_threads()
    try:
        th.set_num_threads(2)
        seen = ThreadsSeen()
        tiny_model(torch_threads=None).learn(STEPS_PER_ITERATION, callback=seen)
        assert seen.threads == {2} and th.get_num_threads() == 2  # None leaves torch's setting alone
        seen = ThreadsSeen()
        tiny_model().learn(STEPS_PER_ITERATION, callback=seen)
        assert seen.threads == {1}  # the library default: one thread while training
        assert th.get_num_threads() == 2  # and the caller's setting afterwards

        class Boom(BaseCallback):
            def _on_step(self) -> bool:
                raise RuntimeError("boom")

        with pytest.raises(RuntimeError, match="boom"):
            tiny_model(torch_threads=1).learn(STEPS_PER_ITERATION, callback=Boom())
        assert th.get_num_threads() == 2  # restored on errors too
    finally:
        th.set_num_threads(before)


def test_adaptation_and_its_evaluation_run_on_torch_threads(monkeypatch):
    import sb3_maml.common.adaptation

    seen: set[int] = set()
    sample = sb3_maml.common.adaptation.TaskSampler.sample

    def recording(self, *args, **kwargs):
        seen.add(th.get_num_threads())
        return sample(self, *args, **kwargs)

    monkeypatch.setattr(sb3_maml.common.adaptation.TaskSampler, "sample", recording)
    before = th.get_num_threads()
    try:
        th.set_num_threads(2)
        model = tiny_model()
        task = model.sample_tasks(1)[0]
        model.adapt(task)
        evaluate_adaptation(model, [task], (0, 1))
        assert seen == {1} and th.get_num_threads() == 2
    finally:
        th.set_num_threads(before)


def test_seeded_models_sample_the_same_tasks_before_learning():
    a, b = tiny_model(seed=7).sample_tasks(3), tiny_model(seed=7).sample_tasks(3)
    np.testing.assert_array_equal([t["goal"] for t in a], [t["goal"] for t in b])
    c = tiny_model(seed=8).sample_tasks(3)
    assert not np.array_equal([t["goal"] for t in a], [t["goal"] for t in c])
    # The same holds for adaptation: two fresh seeded models adapt identically.
    adapted = [tiny_model(seed=7).adapt(a[0]).params for _ in range(2)]
    assert th.equal(*adapted)


def test_adapt_refuses_an_env_without_a_task():
    model = tiny_model()
    with pytest.raises(ValueError, match="no task set"):
        model.adapt(Navigation2DEnv())  # get_task() is None: every reset would draw a new goal
    with pytest.raises(ValueError, match="no task set"):
        model.adapt(Navigation2DVecEnv(2))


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


def test_observation_space_must_be_a_box_and_match_the_model():
    with pytest.raises(TypeError, match="observation space"):
        MAML("MlpPolicy", DiscreteObsEnv(), **TINY)
    model = tiny_model()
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


def test_sampling_an_env_that_never_ends_raises_instead_of_hanging():
    from sb3_maml.common.sampler import DEFAULT_MAX_EPISODE_STEPS, episode_step_limit

    assert episode_step_limit(Navigation2DVecEnv(2)) == DEFAULT_MAX_EPISODE_STEPS
    model = MAML("MlpPolicy", DummyVecEnv([NeverEndingEnv] * 2), seed=0, **TINY)
    with pytest.raises(ValueError, match="never ended an episode within 20 steps"):
        model.learn(1)
    model = MAML("MlpPolicy", NeverEndingEnv(), seed=0, **TINY)  # wrapped by SB3 (Monitor, DummyVecEnv)
    with pytest.raises(ValueError, match="never ended"):
        model.learn(1)


def test_all_non_finite_line_search_is_warned_and_logged(monkeypatch):
    import sb3_maml.maml.maml

    real_trpo_step = sb3_maml.maml.maml.trpo_step

    def nan_trials(theta, loss, grad, hvp, loss_and_kl, **kwargs):
        return real_trpo_step(theta, loss, grad, hvp, lambda p: (float("nan"), float("nan")), **kwargs)

    monkeypatch.setattr(sb3_maml.maml.maml, "trpo_step", nan_trials)
    model = tiny_model()
    capture = capture_logs(model)
    params = model.policy.get_flat_actor_params()
    with pytest.warns(UserWarning, match="non-finite"):
        model.learn(STEPS_PER_ITERATION)
    assert th.equal(model.policy.get_flat_actor_params(), params)
    row = capture.rows[-1]
    assert row["train/step_accepted"] == 0 and row["train/nonfinite"] == 1
    assert "non-finite" in row["train/rejected_because"]


def test_a_clean_step_logs_nonfinite_zero(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = tiny_model(tensorboard_log=str(tmp_path))
    model.learn(STEPS_PER_ITERATION, tb_log_name="run")
    (run_dir,) = tmp_path.iterdir()
    events = EventAccumulator(str(run_dir)).Reload()
    assert [e.value for e in events.Scalars("train/nonfinite")] == [0.0]


def test_hyperparameters_accept_numpy_reals_but_not_bools():
    model = tiny_model(gamma=np.float32(0.99), max_kl=np.float64(0.01), fast_lr=np.float32(0.1))
    assert type(model.gamma) is float and type(model.fast_lr) is float
    model.learn(1)
    with pytest.raises(ValueError, match="gamma"):
        tiny_model(gamma=True)
    with pytest.raises(ValueError, match="fast_lr"):
        tiny_model(fast_lr=np.bool_(True))


class PlainNavigation2DEnv(Navigation2DEnv):
    """The point env declaring no batched VecEnv, as most env packages."""

    sb3_vec_env_cls = None


class BatchedNavigation2DEnv(Navigation2DEnv):
    """The point env declaring a batched VecEnv, as an env package would (``sb3_vec_env_cls``)."""

    sb3_vec_env_cls = staticmethod(lambda env_fns, **kwargs: Navigation2DVecEnv(len(env_fns)))


def test_an_id_gets_the_meta_batch_of_its_declared_batched_vec_env_else_fast_batch_size_copies():
    for name, entry_point in (
        ("PointPlain-v0", PlainNavigation2DEnv),
        ("PointBatched-v0", BatchedNavigation2DEnv),
    ):
        if name not in gym.registry:
            gym.register(name, entry_point=entry_point, max_episode_steps=HORIZON)
    plain = MAML("MlpPolicy", "PointPlain-v0", meta_batch_size=3, fast_batch_size=2)
    assert isinstance(plain.env, DummyVecEnv) and plain.env.num_envs == 2
    batched = MAML("MlpPolicy", "PointBatched-v0", meta_batch_size=3, fast_batch_size=2)
    assert isinstance(batched.env, Navigation2DVecEnv) and batched.env.num_envs == 6
    # vec_env_cls overrides the declared one; env_kwargs reach gym.make.
    chosen = MAML("MlpPolicy", "PointBatched-v0", fast_batch_size=2, vec_env_cls=DummyVecEnv,
                  env_kwargs={"max_episode_steps": 7})  # fmt: skip
    assert isinstance(chosen.env, DummyVecEnv) and chosen.env.num_envs == 2
    assert chosen.env.envs[0].spec.max_episode_steps == 7
    with pytest.raises(ValueError, match="env id only"):
        MAML("MlpPolicy", Navigation2DVecEnv(2), env_kwargs={"max_episode_steps": 7})
    with pytest.raises(TypeError, match="env_kwargs must be a dict"):
        MAML("MlpPolicy", "PointPlain-v0", env_kwargs=[("max_episode_steps", 7)])


class TaskWrapper(gym.Wrapper):
    """Adds the task API to an env without one: the usual way to adapt a third-party env."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._point = Navigation2DEnv()

    def sample_tasks(self, n: int) -> list:
        return self._point.sample_tasks(n)

    def reset_task(self, task) -> None:
        self.env.unwrapped.reset_task(task)


def test_a_wrapper_that_adds_the_task_api_is_accepted_as_an_env_and_inside_a_vec_env():
    model = MAML("MlpPolicy", TaskWrapper(Navigation2DEnv()), meta_batch_size=2, fast_batch_size=2, seed=0)
    model.learn(1)
    MAML(
        "MlpPolicy",
        DummyVecEnv([lambda: TaskWrapper(Navigation2DEnv())]),
        meta_batch_size=2,
        fast_batch_size=2,
    )


def test_the_algorithm_core_imports_no_env_package_and_finds_carmlnav_through_its_entry_point():
    code = (
        "import sys; import sb3_maml, sb3_maml.maml.maml, sb3_maml.common.env_util; "
        "assert 'carml_envs' not in sys.modules, 'sb3_maml imported carml_envs'; "
        "from sb3_maml import MAML; "
        "m = MAML('MlpPolicy', 'CarmlNav-v0', meta_batch_size=2, fast_batch_size=2); "
        "print(type(m.env).__name__, m.env.num_envs)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["CarmlNavVecEnv", "4"]


def test_progress_bar_and_stock_eval_callback_work(tmp_path):
    from stable_baselines3.common.callbacks import EvalCallback

    model = MAML("MlpPolicy", DummyVecEnv([Navigation2DEnv] * 4), seed=0, **TINY)
    eval_cb = EvalCallback(
        DummyVecEnv([lambda: Monitor(Navigation2DEnv())]),
        n_eval_episodes=2,
        eval_freq=100,
        log_path=str(tmp_path),
        verbose=0,
    )
    model.learn(STEPS_PER_ITERATION, callback=eval_cb, progress_bar=True)
    assert model.num_timesteps == STEPS_PER_ITERATION
    assert eval_cb.n_calls == STEPS_PER_ITERATION // 4
    results = np.load(tmp_path / "evaluations.npz")
    assert results["results"].shape == (2, 2) and np.isfinite(results["results"]).all()
    assert np.isfinite(eval_cb.best_mean_reward)


def test_bad_numbers_and_budgets_raise_clear_errors():
    for name, value in [("fast_lr", float("inf")), ("max_kl", float("inf")), ("cg_damping", float("nan"))]:
        with pytest.raises(ValueError, match=name):
            MAML("MlpPolicy", Navigation2DEnv(), **{name: value})
    model = tiny_model()
    for budget in (0, -5, float("inf")):
        with pytest.raises(ValueError, match="total_timesteps"):
            model.learn(budget)
    with pytest.raises(TypeError, match="total_timesteps"):
        model.learn("100")
    assert model.num_timesteps == 0


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.zip \(nor"):
        MAML.load(tmp_path / "nope.zip")
    empty = tmp_path / "empty.zip"
    import zipfile

    with zipfile.ZipFile(empty, "w") as archive:
        archive.writestr("other.txt", "not a model")
    with pytest.raises(ValueError, match="empty.zip is not an SB3 checkpoint"):
        MAML.load(empty)
    truncated = tmp_path / "truncated.zip"
    tiny_model().save(tmp_path / "whole.zip")
    truncated.write_bytes((tmp_path / "whole.zip").read_bytes()[:3000])
    with pytest.raises(ValueError, match="truncated.zip is corrupt or truncated"):
        MAML.load(truncated)


def test_subprocess_sampling_through_vec_env_cls_gives_the_same_run():
    """An env without a batched VecEnv samples in subprocesses with ``vec_env_cls=SubprocVecEnv``, and the
    run equals the in-process one (same seeds, same episodes)."""
    from functools import partial

    from stable_baselines3.common.vec_env import SubprocVecEnv

    if "PointPlain-v0" not in gym.registry:
        gym.register("PointPlain-v0", entry_point=PlainNavigation2DEnv, max_episode_steps=HORIZON)
    params = []
    for vec_env_cls in (DummyVecEnv, partial(SubprocVecEnv, start_method="fork")):
        model = MAML("MlpPolicy", "PointPlain-v0", vec_env_cls=vec_env_cls, seed=5, **TINY)
        model.learn(1)
        params.append(model.policy.get_flat_actor_params())
        model.env.close()
    assert th.equal(params[0], params[1])


def test_learn_takes_a_budget_in_meta_iterations_and_runs_the_papers_200_with_none(monkeypatch):
    import sb3_maml.common.meta_algorithm as maml_module

    model = tiny_model(fast_lr=lambda progress: 0.1 * progress)
    rows = capture_logs(model)  # one row per meta-iteration
    model.learn(n_meta_iterations=3)
    assert len(rows.rows) == 3 and model.inner_loop().fast_lr == pytest.approx(0.0)  # schedule at its end
    model.learn(n_meta_iterations=2, reset_num_timesteps=False)  # counted from where it stands
    assert len(rows.rows) == 5
    monkeypatch.setattr(maml_module, "PAPER_META_ITERATIONS", 4)
    fresh = tiny_model()
    rows = capture_logs(fresh)
    fresh.learn()  # no budget: the paper's meta-iterations
    assert len(rows.rows) == 4
    both = tiny_model()
    rows = capture_logs(both)
    both.learn(STEPS_PER_ITERATION, n_meta_iterations=50)  # whichever budget ends first
    assert len(rows.rows) == 1
    with pytest.raises(ValueError, match="n_meta_iterations"):
        tiny_model().learn(n_meta_iterations=0)
    with pytest.raises(TypeError, match="n_meta_iterations"):
        tiny_model().learn(n_meta_iterations=2.5)


@pytest.mark.stored_data
def test_a_zip_saved_by_the_previous_release_loads_predicts_the_same_and_trains():
    """tests/data/maml_release_2aa7cd6.zip was saved by release 2aa7cd6 (linear baseline, no value net
    options, no saved generators): it loads, acts as it did then (to float32 rounding: the stored actions
    were computed on another CPU, see float_tolerance.py), and goes on learning."""
    data = Path(__file__).resolve().parent / "data"
    saved = np.load(data / "maml_release_2aa7cd6_actions.npz")
    model = MAML.load(data / "maml_release_2aa7cd6.zip", env=Navigation2DVecEnv(4))
    actions = model.predict(saved["obs"], deterministic=True)[0]
    np.testing.assert_allclose(actions, saved["deterministic"], rtol=0, atol=ACTION_ATOL)
    # The exact value (float64) is within half the tolerance of the stored one: any float32 kernel no
    # worse than the one that stored it passes, whatever its summation order.
    params = model.policy.get_flat_actor_params().double()
    with th.no_grad():
        exact, _ = model.policy.mean_log_std(params, th.as_tensor(saved["obs"], dtype=th.float64))
    np.testing.assert_allclose(exact.numpy(), saved["deterministic"], rtol=0, atol=ACTION_ATOL / 2)
    assert model.baseline == "linear" and model.value_baseline is None
    params = model.policy.get_flat_actor_params()
    model.learn(n_meta_iterations=1, reset_num_timesteps=False)
    assert not th.equal(model.policy.get_flat_actor_params(), params)


class _Touch:
    """A pickle that creates a file when unpickled: what a stranger's zip could do."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_load_untrusted_unpickles_nothing_and_loads_the_same_policy(tmp_path):
    import base64
    import json
    import zipfile

    import cloudpickle

    model = tiny_model(policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[]), activation_fn=th.nn.Tanh))
    model.learn(n_meta_iterations=1)
    model.save(tmp_path / "good.zip")
    marker = tmp_path / "pwned"
    with zipfile.ZipFile(tmp_path / "good.zip") as source:
        entries = {name: source.read(name) for name in source.namelist()}
    data = json.loads(entries["data"])
    evil = base64.b64encode(cloudpickle.dumps(_Touch(str(marker)))).decode()
    for key in ("lr_schedule", "policy_kwargs", "_last_obs"):
        data[key][":serialized:"] = evil
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "evil.zip", "w") as target:
        for name, content in entries.items():
            target.writestr(name, content)

    safe = MAML.load_untrusted(tmp_path / "evil.zip", env=Navigation2DVecEnv(4))
    assert not marker.exists()
    obs = np.random.default_rng(1).normal(size=(8, 2)).astype(np.float32)
    np.testing.assert_array_equal(
        safe.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    assert safe.policy_kwargs["activation_fn"] is th.nn.Tanh and safe.fast_lr == model.fast_lr
    safe.learn(n_meta_iterations=1)  # and it trains
    with pytest.raises(TypeError):  # the unpickled fields are None here, after the code ran
        MAML.load(tmp_path / "evil.zip")
    assert marker.exists()  # the ordinary load ran the stranger's code: the reason for load_untrusted


def test_load_overrides_take_effect_and_a_zip_of_the_other_baseline_loads(tmp_path):
    data = Path(__file__).resolve().parent / "data"
    linear_zip = data / "maml_release_2aa7cd6.zip"
    faster = MAML.load(linear_zip, env=Navigation2DVecEnv(4), fast_lr=0.5)
    assert faster.lr_schedule(1.0) == 0.5 and faster.inner_loop().fast_lr == 0.5
    # A linear-baseline zip fine-tuned with the value net: fresh Adam moments, this model's step size.
    vf = dict(baseline="value_net", vf_learning_rate=1e-4)
    switched = MAML.load(linear_zip, env=Navigation2DVecEnv(4), **vf)
    assert switched.value_baseline is not None
    assert switched.value_baseline.optimizer.param_groups[0]["lr"] == 1e-4
    switched.learn(n_meta_iterations=1)
    switched.save(tmp_path / "vf.zip")
    again = MAML.load(tmp_path / "vf.zip", env=Navigation2DVecEnv(4), vf_learning_rate=3e-4)
    assert again.value_baseline.optimizer.param_groups[0]["lr"] == 3e-4
    back = MAML.load(tmp_path / "vf.zip", env=Navigation2DVecEnv(4), baseline="linear")
    assert back.value_baseline is None
    back.learn(n_meta_iterations=1)
    untrusted = MAML.load_untrusted(linear_zip, env=Navigation2DVecEnv(4), vf_epochs=3)
    assert untrusted.vf_epochs == 3


def test_saving_a_loaded_model_before_it_trains_keeps_its_generators(tmp_path):
    straight = tiny_model(seed=3)
    straight.learn(n_meta_iterations=3)
    half = tiny_model(seed=3)
    half.learn(n_meta_iterations=1)
    half.save(tmp_path / "half.zip")
    loaded = MAML.load(tmp_path / "half.zip", env=Navigation2DVecEnv(4))
    loaded.save(tmp_path / "copy.zip")  # before learning: the loaded generators are still pending
    copy = MAML.load(tmp_path / "copy.zip", env=Navigation2DVecEnv(4))
    for model in (loaded, copy):
        model.learn(n_meta_iterations=2, reset_num_timesteps=False)
    expected = straight.policy.get_flat_actor_params()
    assert th.equal(copy.policy.get_flat_actor_params(), expected)


def test_learn_without_an_env_names_the_problem(tmp_path):
    tiny_model().save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="no env"):
        MAML.load(tmp_path / "m.zip").learn(n_meta_iterations=1)


def test_a_save_keeps_the_temporary_of_another_live_save(tmp_path):
    live = tmp_path / f".maml.zip.{os.getppid()}.abc.tmp"  # the parent process: alive
    live.write_bytes(b"being written")
    tiny_model().save(tmp_path / "maml.zip")
    assert live.exists()


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("baseline", ["linear", "value_net"])
def test_the_gpu_path_trains_with_envs_on_the_cpu(tmp_path, baseline):
    model = MAML("MlpPolicy", Navigation2DVecEnv(4), device="cuda", seed=0, baseline=baseline, **TINY)
    params = model.policy.get_flat_actor_params()
    model.learn(n_meta_iterations=2)
    after = model.policy.get_flat_actor_params()
    assert after.device.type == "cuda" and th.isfinite(after).all() and not th.equal(after, params)
    obs = np.zeros((3, 2), dtype=np.float32)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "gpu.zip")
    np.testing.assert_allclose(
        MAML.load(tmp_path / "gpu.zip", device="cpu").predict(obs, deterministic=True)[0], action, atol=1e-5
    )
