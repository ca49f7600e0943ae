"""The statistics a meta-iteration logs of its episodes: the meta-policy's (``before``) and the adapted
policies' (``after``) returns, success and collision rates, over every rank's episodes."""

from __future__ import annotations

import numpy as np

from sb3_maml.common.distributed import Ranks
from sb3_maml.common.sampler import Episodes


def episode_means(ranks: Ranks, before: Episodes, after: Episodes) -> dict[str, float]:
    """The iteration's episode statistics over every rank's episodes (NaN where there are none):
    means of returns and lengths over kept episodes, of the success and collision flags where set."""
    columns: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, episodes in (("before", before), ("after", after)):
        kept = np.ones(episodes.mask.shape[::2], bool) if episodes.dropped is None else ~episodes.dropped
        columns[f"meta/return_{name}"] = (episodes.returns, kept)
        columns[f"meta/success_{name}"] = (episodes.success, ~np.isnan(episodes.success))
        columns[f"meta/collision_{name}"] = (episodes.collision, ~np.isnan(episodes.collision))
        if name == "after":
            columns["rollout/ep_len_mean"] = (episodes.lengths, kept)
    sums = ranks.sums([x for values, where in columns.values() for x in (values[where].sum(), where.sum())])
    means = {
        name: float(sums[2 * i] / sums[2 * i + 1]) if sums[2 * i + 1] else float("nan")
        for i, name in enumerate(columns)
    }
    means["rollout/ep_rew_mean"] = means["meta/return_after"]
    return means
