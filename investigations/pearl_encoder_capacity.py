"""Can PEARL's encoder hold the hidden goal at all? Encoders fitted to the goal by supervised learning.

Usage: ``python investigations/pearl_encoder_capacity.py MODEL.zip [--n-train 400] [--n-test 200]
[--steps 3000] [--seed 0]``. Trained through the critics' error (and a reward decoder's), PEARL's posterior
on the hidden goal held nothing of it (``pearl_goal_probe.py``: R² below 0). This separates the encoder's
form from its training signal: one context episode per task is collected with the zip's own actor on z
from the prior (sampled actions, as PEARL's first context episode), on ``--n-train`` training tasks and
``--n-test`` held-out tasks, and fresh encoders of the zip's sizes are fitted to the tasks' known goals on
the training tasks' context only:

- PEARL's form: per-transition diagonal Gaussian factors multiplied (``ContextEncoder``, z of size 2 = the
  goal's normalised (x, y)), fitted by the goal's negative log-likelihood under the posterior;
- a deep set: the same per-transition network, its outputs averaged over the transitions, then a linear
  map to the goal, fitted by squared error (permutation invariant too, but free to combine transitions
  in any way the average allows).

It prints each one's R² of the goal on the held-out tasks' context (1: the goal known exactly; 0: no more
than the mean goal) after every quarter of the steps: the figures the page "PEARL on the hidden goal"
(docs/misc/hidden_tasks.md) quotes. If the deep set reaches the goal and the product does not, the product
of diagonal factors is what cannot hold it; if neither does, one episode of this actor's data does not fix
the goal. One torch thread.
"""

from __future__ import annotations

import argparse

import torch as th
from pearl_goal_probe import load_pearl  # investigations/, on the path of a script run from it
from torch import nn

from carml_tools.evaluate import held_out_tasks, make_eval_env
from sb3_maml.pearl.adaptation import LatentSampler, _as_context
from sb3_maml.pearl.encoder import ContextEncoder, product_of_gaussians

HALF_ARENA = 5.0  # the fit's goal: (goal - 5) / 5, in [-1, 1] (CarmlNav's arena is [0, 10 m]^2)


def context_episodes(model: object, tasks: list, env_kwargs: dict, seed: int) -> list[th.Tensor]:
    """One episode per task with z from the prior, as the encoder's context vectors [T_m, context_dim]."""
    venv = make_eval_env(len(tasks), env_kwargs, seed)
    sampler = LatentSampler(venv, model.policy)  # type: ignore[attr-defined]
    th.manual_seed(seed)
    z = th.randn(len(tasks), model.latent_dim)  # type: ignore[attr-defined]
    episodes = sampler.sample(list(tasks), z, 1)
    assert episodes is not None
    context = [_as_context(sampler.transitions(episodes, m, 0), model.policy) for m in range(len(tasks))]  # type: ignore[attr-defined]
    venv.close()
    return context


def padded(context: list[th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
    """Context vectors [M, T_max, D] (zeros past each episode's end) and the mask of real ones [M, T_max]."""
    longest = max(len(c) for c in context)
    rows = th.zeros(len(context), longest, context[0].shape[1])
    mask = th.zeros(len(context), longest)
    for m, c in enumerate(context):
        rows[m, : len(c)], mask[m, : len(c)] = c, 1.0
    return rows, mask


class DeepSet(nn.Module):
    """The per-transition network of ``ContextEncoder``, averaged over the real transitions, then linear."""

    def __init__(self, context_dim: int, net_arch: list[int], width: int = 16) -> None:
        super().__init__()
        self.phi = ContextEncoder(context_dim, width // 2, net_arch).net  # outputs width numbers
        self.rho = nn.Linear(width, 2)

    def forward(self, rows: th.Tensor, mask: th.Tensor) -> th.Tensor:
        pooled = (self.phi(rows) * mask[..., None]).sum(1) / mask.sum(1, keepdim=True)
        return self.rho(pooled)


def product_goal(encoder: ContextEncoder, rows: th.Tensor, mask: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """PEARL's posterior over the real transitions only: padded ones get a factor of infinite variance."""
    mu, var = encoder.factors(rows)
    return product_of_gaussians(mu, th.where(mask[..., None] > 0, var, th.full_like(var, 1e12)))


def r2(predicted: th.Tensor, goals: th.Tensor) -> float:
    residual = ((goals - predicted) ** 2).sum()
    return float(1.0 - residual / ((goals - goals.mean(0)) ** 2).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--n-train", type=int, default=400)
    parser.add_argument("--n-test", type=int, default=200)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    model, env_kwargs = load_pearl(args.model)
    data = {}
    for split, n in (("train", args.n_train), ("test", args.n_test)):
        tasks = held_out_tasks(n, env_kwargs, args.seed, split=split)
        rows, mask = padded(context_episodes(model, tasks, env_kwargs, args.seed))
        goals = th.tensor([task.goal[:2] for task in tasks], dtype=th.float32) / HALF_ARENA - 1.0
        data[split] = (rows, mask, goals)
    lengths = data["test"][1].sum(1)
    print(
        f"{args.model}: encoders fitted to the goal on {args.n_train} training tasks' context (one episode "
        f"each, z from the prior; held-out episodes {lengths.mean():.0f} steps on average), R2 on "
        f"{args.n_test} held-out tasks"
    )
    th.manual_seed(args.seed)
    arch, dim = model.policy.encoder_arch, model.policy.context_dim
    product, deep_set = ContextEncoder(dim, 2, arch), DeepSet(dim, arch)
    optimizers = [th.optim.Adam(m.parameters(), lr=1e-3) for m in (product, deep_set)]
    rows, mask, goals = data["train"]
    for step in range(1, args.steps + 1):
        batch = th.randint(len(goals), (64,))
        mu, var = product_goal(product, rows[batch], mask[batch])
        nll = (0.5 * ((goals[batch] - mu) ** 2 / var + th.log(var))).sum(1).mean()
        mse = ((deep_set(rows[batch], mask[batch]) - goals[batch]) ** 2).sum(1).mean()
        for optimizer, loss in zip(optimizers, (nll, mse), strict=True):
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        if step % max(1, args.steps // 4) == 0:
            with th.no_grad():
                test_rows, test_mask, test_goals = data["test"]
                train_r2 = r2(product_goal(product, rows, mask)[0], goals), r2(deep_set(rows, mask), goals)
                test_r2 = (
                    r2(product_goal(product, test_rows, test_mask)[0], test_goals),
                    r2(deep_set(test_rows, test_mask), test_goals),
                )
            print(
                f"step {step}: product of Gaussians R2 {test_r2[0]:.3f} (training tasks {train_r2[0]:.3f}); "
                f"deep set R2 {test_r2[1]:.3f} (training tasks {train_r2[1]:.3f})"
            )


if __name__ == "__main__":
    main()
