"""A value network shared by all tasks: the learned alternative to the per-task linear baseline.

The linear baseline (``baseline.py``) is refitted on each task's own 20 episodes, from features linear
and quadratic in each observation; a value that hinges on the nearest obstacle (a minimum over LIDAR
beams) is out of its reach, and the fit on its own targets shrinks the advantages it is subtracted from.
This baseline is the policy's own value head (``net_arch=dict(vf=[...])``, as in PPO), trained across
tasks by regression on TD(lambda) returns. As in PPO and TRPO with a learned critic, the advantages of
a batch come from the network as it was before that batch is fitted, so they are never fitted to their
own noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th

from sb3_maml.common.batch import Batch
from sb3_maml.common.distributed import Ranks
from sb3_maml.common.policies import MAMLPolicy


class ValueBaseline:
    """V(s) from ``policy``'s value head, fitted with Adam on minibatches of the iteration's steps.

    :param policy: the policy whose ``mlp_extractor.value_net`` and ``value_net`` give V(s)
    :param learning_rate: Adam's step size
    :param n_epochs: passes over an iteration's steps per fit
    :param batch_size: steps per minibatch
    :param ranks: data-parallel ranks: each fits on the steps of all of them, gathered in task order,
        so the fit, like everything else, does not depend on how the tasks are split
    """

    def __init__(
        self,
        policy: MAMLPolicy,
        learning_rate: float,
        n_epochs: int,
        batch_size: int,
        ranks: Ranks | None = None,
    ) -> None:
        self.policy = policy
        self.ranks = Ranks() if ranks is None else ranks
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        params = [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
        self.optimizer = th.optim.Adam(params, lr=learning_rate)

    @th.no_grad()
    def __call__(self, obs: th.Tensor) -> th.Tensor:
        """Values [M, ...] of per-task observations [M, ..., obs_dim], one task at a time: a matrix
        product's kernel (and so its rounding) can depend on its row count, so each task's values are
        computed alone, the same whichever other tasks share its rank."""
        if obs.dim() < 3:
            return self._values(obs)
        return th.stack([self._values(task_obs) for task_obs in obs])

    def _values(self, obs: th.Tensor) -> th.Tensor:
        # The critic's modules directly: SB3's predict_values casts observations to float32, which a
        # float64 policy cannot multiply.
        flat = obs.reshape(-1, obs.shape[-1])
        latent = self.policy.mlp_extractor.forward_critic(self.policy.vf_features_extractor(flat))
        return self.policy.value_net(latent).view(obs.shape[:-1])

    def fit(self, batches: Sequence[Batch], generator: th.Generator | None = None) -> float:
        """Regress V on the ``returns`` of every valid step of ``batches``, shuffled with ``generator``
        (a CPU generator; default the global torch RNG); the mean squared error of the last epoch."""
        gather = self.ranks.gather_rows
        obs = th.cat([gather(b.obs[b.mask > 0]) for b in batches])
        targets = th.cat([gather(_returns(b)[b.mask > 0]) for b in batches])
        n = len(targets)
        loss_sum = 0.0
        for _ in range(self.n_epochs):
            loss_sum = 0.0
            for rows in th.randperm(n, generator=generator).to(obs.device).split(self.batch_size):
                loss = th.nn.functional.mse_loss(self._values(obs[rows]), targets[rows])
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                loss_sum += float(loss.detach()) * len(rows)
        return loss_sum / max(n, 1)


def _returns(batch: Batch) -> th.Tensor:
    if batch.returns is None:
        raise ValueError("ValueBaseline.fit needs batches processed with it (their TD(lambda) returns)")
    return batch.returns
