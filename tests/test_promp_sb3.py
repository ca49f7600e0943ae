"""ProMP's own part of the SB3 behaviour: it learns and logs its outer step, adapts and evaluates, names its
own bad hyperparameters, adapts its KL penalty as the reference does, and restores its parameters when the
objective goes non-finite. Save/load, exact resume (Adam's moments and the penalty's coefficients included),
seeding and the shared checks run for every meta-algorithm in ``test_sb3_behaviour.py``."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from carml_tools.log_rows import capture_logs
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import AdaptedPolicy, ProMP, evaluate_adaptation
from sb3_maml.promp.objective import ProMPObjective

TINY = dict(
    meta_batch_size=2, fast_batch_size=2, n_epochs=3, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[]))
)


def tiny_promp(seed: int = 0, **kwargs) -> ProMP:
    return ProMP("MlpPolicy", Navigation2DVecEnv(4), seed=seed, **{**TINY, **kwargs})


def test_promp_learns_logs_its_outer_step_adapts_and_evaluates():
    model = tiny_promp()
    rows = capture_logs(model)
    before = model.policy.get_flat_actor_params()
    model.learn(n_meta_iterations=2)
    assert len(rows.rows) == 2 and not th.equal(before, model.policy.get_flat_actor_params())
    for key in (
        "train/loss_before",
        "train/loss_after",
        "train/clip_fraction",
        "train/inner_kl",
        "time/outer_s",
    ):
        assert key in rows.rows[-1], key
    assert rows.rows[0]["train/inner_kl"] > 0  # the epochs moved the pre-adaptation policy
    task = model.sample_tasks(1)[0]
    policy = model.adapt(task)
    assert isinstance(policy, AdaptedPolicy)
    obs = model.get_env().reset()
    action, _ = policy.predict(obs[:1], deterministic=True)
    assert action.shape == (1, 2)
    results = evaluate_adaptation(model, model.sample_tasks(2), num_steps=(0, 1), n_episodes=2)
    assert len(results) == 2


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(clip_range=1.5), "clip_range"),
        (dict(n_epochs=0), "n_epochs"),
        (dict(learning_rate=-1.0), "learning_rate"),
        (dict(init_inner_kl_penalty=-1.0), "init_inner_kl_penalty"),
        (dict(target_inner_kl=0.0), "target_inner_kl"),
    ],
)
def test_bad_hyperparameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tiny_promp(**kwargs)
    with pytest.raises(TypeError, match="adaptive_inner_kl_penalty"):
        tiny_promp(adaptive_inner_kl_penalty="yes")


def test_the_adaptive_penalty_halves_below_and_doubles_above_its_target():
    low = tiny_promp(adaptive_inner_kl_penalty=True, target_inner_kl=1e3, init_inner_kl_penalty=0.1)
    low.learn(n_meta_iterations=1)
    assert low.inner_kl_coef == [0.05]
    high = tiny_promp(adaptive_inner_kl_penalty=True, target_inner_kl=1e-12, init_inner_kl_penalty=0.1)
    high.learn(n_meta_iterations=1)
    assert high.inner_kl_coef == [0.2]
    fixed = tiny_promp(init_inner_kl_penalty=0.1)
    fixed.learn(n_meta_iterations=1)
    assert fixed.inner_kl_coef == [0.1]


def test_a_non_finite_gradient_restores_the_parameters_and_warns(monkeypatch):
    model = tiny_promp()
    before = model.policy.get_flat_actor_params()
    real = ProMPObjective.evaluate

    def poisoned(self, theta, need_gradient=True):
        result = real(self, theta, need_gradient)
        if result.gradient is not None:
            result.gradient = th.full_like(result.gradient, np.nan)
        return result

    monkeypatch.setattr(ProMPObjective, "evaluate", poisoned)
    rows = capture_logs(model)
    with pytest.warns(UserWarning, match="non-finite"):
        model.learn(n_meta_iterations=1)
    assert th.equal(before, model.policy.get_flat_actor_params())
    assert rows.rows[-1]["train/nonfinite"] == 1
