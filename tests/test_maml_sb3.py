"""MAML's own part of the SB3 behaviour: its TensorBoard tags, Meta-SGD, TRPO's rejections, its curvature
options, adaptation and its threads, and zips of earlier releases. What every meta-algorithm shares
(save/load, exact resume, callbacks, seeding, bad input, non-finite data) is in ``test_sb3_behaviour.py``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
from float_tolerance import ACTION_ATOL
from stable_baselines3.common.callbacks import BaseCallback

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


def test_maml_s_own_numbers_are_checked_by_name_and_take_numpy_reals():
    for name, value in [("max_kl", float("inf")), ("cg_damping", float("nan"))]:
        with pytest.raises(ValueError, match=name):
            MAML("MlpPolicy", Navigation2DEnv(), **{name: value})
    model = tiny_model(max_kl=np.float64(0.01), cg_damping=np.float32(1e-5))
    model.learn(1)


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


def test_an_explicit_curvature_dtype_is_saved_and_trains(tmp_path):
    """Bad values and "auto" are tests/test_curvature_dtype.py's."""
    model = tiny_model(curvature_dtype=th.bfloat16)
    assert model.curvature_dtype == "bfloat16"
    params = model.policy.get_flat_actor_params()
    model.learn(STEPS_PER_ITERATION)
    assert not th.equal(model.policy.get_flat_actor_params(), params)
    model.save(tmp_path / "maml.zip")
    assert MAML.load(tmp_path / "maml.zip").curvature_dtype == "bfloat16"
    # Keyword overrides at load time are validated and normalized too (SB3 sets them directly).
    assert MAML.load(tmp_path / "maml.zip", curvature_dtype=th.float32).curvature_dtype == "float32"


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


def test_adapt_refuses_an_env_without_a_task():
    model = tiny_model()
    with pytest.raises(ValueError, match="no task set"):
        model.adapt(Navigation2DEnv())  # get_task() is None: every reset would draw a new goal
    with pytest.raises(ValueError, match="no task set"):
        model.adapt(Navigation2DVecEnv(2))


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


@pytest.mark.slow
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
