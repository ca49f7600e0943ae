"""From episodes to the policy-gradient batch: discounted returns, baseline, GAE, packing.

Every quantity is computed on the padded [task, t, episode] layout, where the recursions over t are
plain; the result is then packed per task to its valid steps only ([task, N] with N the largest
number of valid steps of any task), so the networks never run on padding.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypedDict, Unpack

import torch as th

from sb3_maml.common.distributed import Ranks
from sb3_maml.common.linear_baseline import linear_baseline_values
from sb3_maml.common.sampler import Episodes


@dataclass
class Batch:
    """Policy-gradient data of a meta-batch, packed per task: [M, N, ...] with a 0/1 ``mask``."""

    obs: th.Tensor
    actions: th.Tensor
    advantages: th.Tensor
    mask: th.Tensor
    episode: th.Tensor | None = None  # [M, N] index of each row's episode within its task (long)
    returns: th.Tensor | None = None  # [M, N] TD(lambda) returns, the value net's targets (else None)

    def subsample_episodes(self, fraction: float, keys: th.Tensor | None = None) -> tuple[Batch, th.Tensor]:
        """The rows of ``round(fraction * B_m)`` (at least one) of the B_m episodes with valid rows of
        each task m (dropped episodes have none), packed again; and their indices [M, n] into this
        batch's rows. The episodes with the smallest ``keys`` [M, >= B] are chosen (default: uniform
        keys from the global torch RNG). Without ``episode`` ids (a hand-made batch) each valid row
        counts as an episode."""
        n_tasks, n_rows = self.mask.shape
        if self.episode is None:
            episode = th.arange(n_rows, device=self.mask.device).expand(n_tasks, -1)
        else:
            episode = self.episode
        n_episodes = int(episode.max()) + 1 if episode.numel() else 1
        # Episodes with valid rows per task (a dropped episode has none): the draw is among these.
        rows = th.zeros(n_tasks, n_episodes, dtype=self.mask.dtype, device=episode.device)
        rows.scatter_add_(1, episode, self.mask)
        has_rows = rows > 0
        keep = th.clamp(th.round(fraction * has_rows.sum(1)), min=1).unsqueeze(1)
        if keys is None:
            keys = th.rand(n_tasks, n_episodes)
        elif keys.shape[0] != n_tasks or keys.shape[1] < n_episodes:
            raise ValueError(f"keys must be [{n_tasks}, >= {n_episodes}], got {list(keys.shape)}")
        keys = keys[:, :n_episodes].to(episode.device).masked_fill(~has_rows, 2.0)
        rank = keys.argsort(dim=1).argsort(dim=1)  # each episode's place in its task's random order
        chosen = (rank < keep) & has_rows
        sub_mask = self.mask * th.gather(chosen, 1, episode).to(self.mask.dtype)
        index, packed = _pack(sub_mask)
        batch = Batch(
            _gather(self.obs, index),
            _gather(self.actions, index),
            _gather(self.advantages, index) * packed,
            packed,
            _gather(episode, index),
            None if self.returns is None else _gather(self.returns, index) * packed,
        )
        return batch, index


def discounted_returns(rewards: th.Tensor, mask: th.Tensor, gamma: float) -> th.Tensor:
    """R_t = sum_k gamma^k r_{t+k} within each episode; rewards and mask are [M, T, B]."""
    returns = th.zeros_like(rewards)
    running = th.zeros_like(rewards[:, 0])
    for t in range(rewards.shape[1] - 1, -1, -1):
        running = (rewards[:, t] + gamma * running) * mask[:, t]
        returns[:, t] = running
    return returns


def gae_advantages(
    rewards: th.Tensor, values: th.Tensor, mask: th.Tensor, gamma: float, gae_lambda: float
) -> th.Tensor:
    """Generalized advantage estimation (Schulman et al. 2016); the value after an episode's last
    step is 0 (as in MAML and pytorch-maml-rl)."""
    values = values * mask
    next_values = th.cat([values[:, 1:], th.zeros_like(values[:, :1])], dim=1)
    deltas = (rewards + gamma * next_values - values) * mask
    advantages = th.zeros_like(rewards)
    running = th.zeros_like(rewards[:, 0])
    for t in range(rewards.shape[1] - 1, -1, -1):
        running = (deltas[:, t] + gamma * gae_lambda * running) * mask[:, t]
        advantages[:, t] = running
    return advantages


def _pack(mask: th.Tensor, min_rows: int = 0) -> tuple[th.Tensor, th.Tensor]:
    """Indices [M, N] into the flattened (t, episode) axis putting each task's valid steps first,
    and the packed mask [M, N]; N is the largest count of valid steps, or ``min_rows`` if larger."""
    order = th.argsort(mask == 0, dim=1, stable=True)
    counts = mask.sum(1).long()
    n = min(max(int(counts.max()), min_rows), mask.shape[1])
    packed = (th.arange(n, device=mask.device).unsqueeze(0) < counts.unsqueeze(1)).to(mask.dtype)
    return order[:, :n], packed


def _gather(x: th.Tensor, index: th.Tensor) -> th.Tensor:
    """x [M, L, ...] gathered at index [M, N] along dim 1."""
    # Whole rows through index_select on the flattened (task, L) axis: 2.5x faster than th.gather
    # with an index expanded over the trailing dimensions.
    n_tasks, length = x.shape[:2]
    rows = index + th.arange(n_tasks, device=index.device).unsqueeze(1) * length
    return (
        x.reshape(n_tasks * length, *x.shape[2:])
        .index_select(0, rows.flatten())
        .view(*index.shape, *x.shape[2:])
    )


class _To(TypedDict):
    """Where `process_episodes` puts its tensors (``.to(**to)``)."""

    dtype: th.dtype
    device: th.device | str


def process_episodes(
    episodes: Episodes,
    gamma: float,
    gae_lambda: float,
    normalize_advantages: bool,
    dtype: th.dtype = th.float32,
    device: th.device | str = "cpu",
    value_fn: Callable[[th.Tensor], th.Tensor] | None = None,
) -> Batch:
    """GAE advantages (normalized per task if asked) on the packed valid steps.

    The baseline is the linear one fitted per task on discounted returns (``value_fn=None``; the value
    after an episode's last step is 0), or ``value_fn`` (observations [..., d] -> values [...]), a
    learned value: then a truncated episode is bootstrapped with the value of the observation it was
    cut at, and the batch carries the TD(lambda) returns (advantages + values) to fit it on."""
    to = _To(dtype=dtype, device=device)
    n_tasks, horizon, n_eps = episodes.rewards.shape
    rewards = th.as_tensor(episodes.rewards).to(**to)
    mask = th.as_tensor(episodes.mask).to(**to)
    obs = th.as_tensor(episodes.obs).to(**to).reshape(n_tasks, horizon * n_eps, -1)
    actions = th.as_tensor(episodes.actions).to(**to).reshape(n_tasks, horizon * n_eps, -1)

    index, packed_mask = _pack(mask.reshape(n_tasks, -1), episodes.pack_rows)
    packed_obs = _gather(obs, index)
    if value_fn is None:
        # Row (t, b) of the flattened axis is t * n_eps + b: step and episode come from the index itself.
        returns = _gather(discounted_returns(rewards, mask, gamma).reshape(n_tasks, -1), index)
        packed_values = linear_baseline_values(packed_obs, (index // n_eps).to(dtype), returns, packed_mask)
    else:
        packed_values = value_fn(packed_obs).to(**to) * packed_mask
        rewards = rewards + gamma * _bootstrap(episodes, value_fn, mask, **to)
    values = th.zeros(n_tasks, horizon * n_eps, **to).scatter_(1, index, packed_values)

    advantages = gae_advantages(rewards, values.view_as(rewards), mask, gamma, gae_lambda)
    advantages = _gather(advantages.reshape(n_tasks, -1), index) * packed_mask
    targets = None if value_fn is None else advantages + packed_values
    if normalize_advantages:
        count = packed_mask.sum(1, keepdim=True).clamp(min=1)
        mean = advantages.sum(1, keepdim=True) / count
        var = ((advantages - mean).pow(2) * packed_mask).sum(1, keepdim=True) / count
        advantages = (advantages - mean) / (var.sqrt() + 1e-8) * packed_mask
    return Batch(packed_obs, _gather(actions, index), advantages, packed_mask, index % n_eps, targets)


def _bootstrap(
    episodes: Episodes, value_fn: Callable[[th.Tensor], th.Tensor], mask: th.Tensor, **to: Unpack[_To]
) -> th.Tensor:
    """[M, T, B]: V(final observation) at the last step of each truncated episode, 0 elsewhere."""
    bootstrap = th.zeros_like(mask)
    if episodes.truncated is None or not episodes.truncated.any():
        return bootstrap
    truncated = th.as_tensor(episodes.truncated, device=mask.device)
    values = value_fn(th.as_tensor(episodes.final_obs).to(**to)).to(mask.dtype)
    final_values = th.where(truncated, values, th.zeros_like(values))  # not NaN * 0 where not truncated
    last = (mask.sum(1).long() - 1).clamp(min=0)  # [M, B]
    bootstrap.scatter_(1, last.unsqueeze(1), final_values.unsqueeze(1))
    return bootstrap


def kept_tasks(batches: Sequence[Batch]) -> th.Tensor:
    """[M] bool: the tasks with at least one valid step in every one of ``batches``."""
    kept = batches[0].mask.sum(1) > 0
    for batch in batches[1:]:
        kept = kept & (batch.mask.sum(1) > 0)
    return kept


def task_weights(batches: Sequence[Batch], ranks: Ranks) -> th.Tensor:
    """[M] weights of the meta-batch's task means: 1 / (tasks kept on every rank) for a kept task, 0 for a
    task with no valid step in one of ``batches`` (all its episodes dropped as non-finite)."""
    kept = kept_tasks(batches)
    (n_kept,) = ranks.sums([kept.sum()])
    if n_kept == 0:
        raise ValueError("no task of the meta-batch has valid steps in all of its batches")
    return kept.to(batches[-1].mask.dtype) / n_kept
