"""Does PEARL's posterior know the hidden goal? A linear probe from the posterior mean to the goal.

Usage: ``python investigations/pearl_goal_probe.py MODEL.zip [--n-tasks 100] [--seed 0] [--episodes 3]``.
On a hidden-goal PEARL zip (``trained_agents/pearl/CarmlNavHiddenGoal-v0_1``), the evaluation protocol of
``carml_tools.evaluate`` collects context episodes by posterior sampling on the held-out tasks and on the
model's own training tasks; after each k it fits the goal's (x, y) from the posterior mean μ_k by least
squares with an intercept (5-fold cross-validated) and prints R² (the share of the goals' variance the fit
explains on the folds left out: 0 or below knows nothing, 1 everything), the posterior's mean standard
deviation, and how often a second, independent run of context episodes gives each task the posterior mean
nearest to its first one (1 / n_tasks by chance: a rate above that is a z that tells the tasks apart).
It tells the failures apart that the page "PEARL on the hidden goal" (docs/misc/hidden_tasks.md) has to
choose between: an encoder that does not identify the goal (R² near 0) though it may tell tasks apart by
something else, or an actor that does not use what the encoder identified (R² high, success low). One
torch thread.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch as th

from carml_tools.evaluate import detect_algo, held_out_tasks, load_model, make_eval_env, saved_env_kwargs


def cross_validated_r2(features: np.ndarray, targets: np.ndarray, folds: int = 5) -> float:
    """R² of least squares (with an intercept) on the folds left out, pooled over the targets' columns."""
    n = len(features)
    order = np.random.default_rng(0).permutation(n)
    design = np.hstack([features, np.ones((n, 1))])
    predicted = np.empty_like(targets)
    for fold in np.array_split(order, folds):
        train = np.setdiff1d(order, fold)
        weights, *_ = np.linalg.lstsq(design[train], targets[train], rcond=None)
        predicted[fold] = design[fold] @ weights
    residual = ((targets - predicted) ** 2).sum()
    total = ((targets - targets.mean(axis=0)) ** 2).sum()
    return float(1.0 - residual / total)


def load_pearl(path: str) -> tuple[Any, dict[str, Any]]:
    """A PEARL zip's model and the env keyword arguments it was trained with; any other zip: ValueError."""
    if detect_algo(path) != "pearl":
        raise ValueError(f"{path} is not a PEARL zip")
    return load_model(path, "pearl"), saved_env_kwargs(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--n-tasks", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=3, help="context episodes (k = 0..this)")
    args = parser.parse_args()
    th.set_num_threads(1)
    model, env_kwargs = load_pearl(args.model)
    splits = {
        "held-out": held_out_tasks(args.n_tasks, env_kwargs, args.seed),
        "training": list(model.train_tasks or [])[: args.n_tasks],
    }
    print(f"{args.model}: linear probe posterior mean -> goal (x, y), 5-fold cross-validated")
    for name, tasks in splits.items():
        if not tasks:
            print(f"{name}: the zip holds no training tasks")
            continue
        goals = np.array([task.goal[:2] for task in tasks])
        runs = []
        for seed in (args.seed, args.seed + 1):  # two independent runs of context episodes
            venv = make_eval_env(len(tasks), env_kwargs, seed)
            th.manual_seed(seed)
            runs.append([(mu.numpy().astype(np.float64), var.clone()) for _, mu, var, _ in
                         model.posterior_path(list(tasks), args.episodes, 1, env=venv)])  # fmt: skip
            venv.close()
        for k, ((mu, var), (mu_again, _)) in enumerate(zip(*runs, strict=True)):
            r2 = cross_validated_r2(mu, goals) if k else 0.0
            distances = ((mu_again[:, None, :] - mu[None, :, :]) ** 2).sum(-1)
            match = float((distances.argmin(axis=1) == np.arange(len(tasks))).mean()) if k else 0.0
            print(
                f"{name} tasks ({len(tasks)}), after {k} context episode(s): R2 {r2:.3f}, "
                f"mean posterior std {var.sqrt().mean():.3f}, nearest-mean match {match:.2f}"
            )


if __name__ == "__main__":
    main()
