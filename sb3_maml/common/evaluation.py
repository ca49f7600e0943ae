"""How well the meta-policy adapts: return, success and collision rates after 0, 1, ... inner steps; and the
one per-episode record (``Episode``) that evaluations report, made from the sampler's ``Episodes``."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from stable_baselines3.common.type_aliases import GymEnv

from sb3_maml.common.adaptation import MetaLearner, adaptation_path
from sb3_maml.common.sampler import Episodes

OUTCOMES = ("success", "collision", "timeout")
Z95 = 1.959963984540054  # two-sided 95 % standard normal quantile


def mean_interval(values: Sequence[float] | np.ndarray, z: float = Z95) -> tuple[float, float, float]:
    """Mean and its normal-approximation interval (sample standard deviation; zero width for one value)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("mean_interval needs at least one value")
    mean = float(x.mean())
    half = z * float(x.std(ddof=1)) / math.sqrt(x.size) if x.size > 1 else 0.0
    return mean, mean - half, mean + half


@dataclass(frozen=True)
class Episode:
    """One evaluated episode: which task, its return, how it ended (``OUTCOMES``), its length and, where
    the evaluation tracks one, the observed position path (CarmlNav: ``obs[config.position_slice]``)."""

    task: int
    ret: float
    outcome: str
    length: int
    path: np.ndarray | None = field(default=None, repr=False)


def classify(info: dict[str, Any]) -> str:
    """How an episode ended, from the env's final ``info`` (collision wins, as in the env)."""
    if info.get("collision", False):
        return "collision"
    if info.get("is_success", False):
        return "success"
    return "timeout"


def episode_records(episodes: Episodes, xy: slice | None = None) -> list[Episode]:
    """Padded ``Episodes`` [task, t, episode] as a flat list of ``Episode`` records; ``xy``: where a
    position sits in an observation, for the records' paths (None: no paths). Episodes dropped as
    non-finite get no record."""
    returns, lengths = episodes.returns, episodes.lengths
    out = []
    for m in range(returns.shape[0]):
        for b in range(returns.shape[1]):
            if episodes.dropped is not None and episodes.dropped[m, b]:
                continue  # non-finite data: no record
            info = {"collision": episodes.collision[m, b] == 1, "is_success": episodes.success[m, b] == 1}
            path = None if xy is None else episodes.obs[m, : lengths[m, b], b, xy].astype(np.float64)
            out.append(Episode(m, float(returns[m, b]), classify(info), int(lengths[m, b]), path))
    return out


def _rate(flags: np.ndarray) -> float:
    return float(np.nanmean(flags)) if not np.isnan(flags).all() else float("nan")


@runtime_checkable
class InfersContext(Protocol):
    """A meta-learner that adapts by inferring a task variable from context episodes (``PEARL``)."""

    def posterior_path(
        self, tasks: list[Any], max_episodes: int, n_episodes: int, env: GymEnv | None = None
    ) -> Iterable[tuple[int, Any, Any, Episodes | None]]: ...


def evaluate_adaptation(
    model: MetaLearner | InfersContext,
    tasks: Sequence[Any],
    num_steps: Sequence[int] = (0, 1),
    n_episodes: int | None = None,
    fast_lr: float | None = None,
    env: GymEnv | None = None,
) -> dict[int, dict[str, float]]:
    """Adapt to every task at once and report, for each number of inner steps k in ``num_steps``, the
    episodes of the policy adapted with k steps (MAML's test protocol: the episodes sampled with
    theta^k are also the data of step k + 1). For ``PEARL`` k counts context episodes: stage k's
    episodes act on z drawn from the posterior of the first k (``PEARL.posterior_path``), and
    ``n_episodes`` defaults to 1.

    :param model: a trained ``MAML``, ``ProMP`` or ``PEARL`` model
    :param tasks: tasks to adapt to (e.g. the env's ``sample_tasks(n, split="test")``)
    :param num_steps: the step counts to report (0 is the meta-policy)
    :param n_episodes: episodes per task and per step (default ``model.fast_batch_size``)
    :param fast_lr: inner step size (default: the model's, its learned per-parameter sizes with
        ``learn_fast_lr``); a float replaces them
    :param env: env to evaluate in (default the model's env); it must offer the task API
    :return: ``{k: {"mean_return", "std_return", "return_low", "return_high", "success_rate",
        "collision_rate", "n_episodes"}}``; ``return_low``/``return_high``: the mean return's 95 % normal
        interval with the task as the unit (over per-task mean returns, as the meta-RL literature reports
        "± over test tasks"; zero width for one task); a rate is NaN where the env's info has no
        ``is_success`` / ``collision``
    """
    if len(tasks) == 0:
        raise ValueError("tasks is empty")
    steps = sorted({int(k) for k in num_steps})
    if not steps or steps[0] < 0:
        raise ValueError(f"num_steps must be non-negative integers, got {num_steps!r}")
    results: dict[int, dict[str, float]] = {}
    if isinstance(model, InfersContext):  # PEARL: k counts context episodes, not inner steps
        if fast_lr is not None:
            raise ValueError(f"{type(model).__name__} takes no gradient step: fast_lr does not apply")
        stages = model.posterior_path(list(tasks), steps[-1], n_episodes or 1, env)
        path: list[tuple[int, Any, Episodes | None]] = [(k, mu, eps) for k, mu, _, eps in stages]
    else:
        vec_env = model.evaluation_env(env)
        with model.using_torch_threads():
            path = list(adaptation_path(model, vec_env, list(tasks), steps[-1], n_episodes, fast_lr))
    for k, _, episodes in path:
        if k in steps:
            assert episodes is not None  # adaptation_path samples at every step (sample_last)
            returns = episodes.returns
            _, low, high = mean_interval(returns.mean(axis=1, dtype=np.float64))  # the task is the unit
            results[k] = {
                "mean_return": float(returns.mean(dtype=np.float64)),
                "std_return": float(returns.std(dtype=np.float64)),
                "return_low": low,
                "return_high": high,
                "success_rate": _rate(episodes.success),
                "collision_rate": _rate(episodes.collision),
                "n_episodes": int(returns.size),
            }
    return results
