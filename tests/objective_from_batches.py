"""A ``MetaObjective`` from inner batches given up front, for the maths tests (training builds the inner
steps as it samples)."""

from __future__ import annotations

from collections.abc import Sequence

import torch as th

from sb3_maml.common.batch import Batch
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.maml.objective import MetaObjective


def objective_from_batches(
    inner_loop: InnerLoop,
    theta_old: th.Tensor,
    inner_batches: Sequence[Batch],
    valid_batch: Batch,
    first_order: bool = False,
    **kwargs,
) -> MetaObjective:
    """Each inner batch taken as sampled where its step starts, then the objective on ``valid_batch``."""
    steps: list[InnerStep] = []
    params = theta_old
    for batch in inner_batches:
        steps.append(inner_loop.step(params, batch, keep_curvature=not first_order))
        params = steps[-1].adapted
    return MetaObjective(inner_loop, theta_old, steps, valid_batch, first_order, **kwargs)
