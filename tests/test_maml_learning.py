"""MAML learns on the MAML paper's 2-D point navigation: adaptation helps, meta-training helps more."""

from __future__ import annotations

import numpy as np
import pytest

from carml_tools.log_rows import capture_logs
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML
from sb3_maml.common.callbacks import StopAfterMetaIterations


@pytest.mark.slow
def test_adaptation_and_meta_training_improve_the_return():
    tasks, episodes, iterations = 10, 10, 6
    model = MAML(
        "MlpPolicy",
        Navigation2DVecEnv(tasks * episodes),
        meta_batch_size=tasks,
        fast_batch_size=episodes,
        seed=0,
    )
    capture = capture_logs(model)
    model.learn(10**9, callback=StopAfterMetaIterations(iterations))
    before = np.array([r["meta/return_before"] for r in capture.rows])
    after = np.array([r["meta/return_after"] for r in capture.rows])
    assert len(after) == iterations
    # One inner step helps in every late iteration, by a margin (returns are about -50 here).
    assert np.all(after[-3:] > before[-3:] + 3.0), (before, after)
    # Meta-training improves the post-adaptation return.
    assert after[-2:].mean() > after[:2].mean() + 3.0, after
