"""Checking constructor arguments with errors that name the argument: rules that each check one value, the
rules of the arguments every meta-algorithm shares, and ``learn``'s budget. Each algorithm states the rules
of its own arguments beside its class; the checks run in the constructor and again in ``_setup_model``,
since ``load(..., name=value)`` sets attributes without the constructor."""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from sb3_maml.common.losses import INNER_LOSSES

BASELINES = ("linear", "value_net")
# What the inner loop adapts: every actor parameter (MAML), the head (ANIL) or a context (CAVIA).
ADAPTED = ("all", "head", "context")

# A rule raises ValueError/TypeError naming the argument (its first parameter) when the value is invalid.
Rule = Callable[[str, Any], None]


def is_real(value: Any) -> bool:
    """A real number (Python or numpy, e.g. np.float32), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_count(value: Any, low: int) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and bool(value >= low)


def flag(name: str, value: Any) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {value!r}")


def count(low: int, optional: bool = False) -> Rule:
    """An integer >= ``low`` (or None, if ``optional``)."""

    def rule(name: str, value: Any) -> None:
        if optional and value is None:
            return
        if not _is_count(value, low):
            raise ValueError(
                f"{name} must be {'None or ' if optional else ''}an integer >= {low}, got {value!r}"
            )

    return rule


def positive(schedule: bool = False) -> Rule:
    """A positive finite real (or a schedule of the remaining progress, as SB3's PPO takes them)."""

    def rule(name: str, value: Any) -> None:
        if schedule and callable(value):
            return
        if not (is_real(value) and 0 < value < np.inf):
            raise ValueError(f"{name} must be a positive finite float, got {value!r}")

    return rule


def in_range(ok: Callable[[float], bool], schedule: bool = False) -> Rule:
    """A real for which ``ok`` holds (or a schedule)."""

    def rule(name: str, value: Any) -> None:
        if schedule and callable(value):
            return
        if not is_real(value) or not ok(value):
            raise ValueError(f"{name} has an invalid value {value!r}")

    return rule


def one_of(choices: tuple[str, ...], optional: bool = False) -> Rule:
    def rule(name: str, value: Any) -> None:
        if not (optional and value is None) and value not in choices:
            raise ValueError(
                f"{name} must be {'None or ' if optional else ''}one of {choices}, got {value!r}"
            )

    return rule


def _fast_lr(name: str, value: Any) -> None:
    if not callable(value) and not (is_real(value) and 0 < value < np.inf):
        raise ValueError(f"{name} must be a positive finite float or a schedule, got {value!r}")


# The arguments of MetaAlgorithm, which every meta-algorithm takes (also the model's attributes).
SHARED_RULES: dict[str, Rule] = {
    "learn_fast_lr": flag,
    "fast_lr": _fast_lr,
    "fast_lr_learning_rate": positive(),
    "vf_learning_rate": positive(),
    "num_inner_steps": count(0),
    "meta_batch_size": count(1),
    "fast_batch_size": count(1),
    "vf_epochs": count(1),
    "vf_batch_size": count(1),
    "gamma": in_range(lambda v: 0 < v <= 1),
    "gae_lambda": in_range(lambda v: 0 <= v <= 1),
    "torch_threads": count(1, optional=True),
    "baseline": one_of(BASELINES),
    "valid_baseline": one_of(BASELINES, optional=True),
    "inner_loss": one_of(INNER_LOSSES),
    "adapted_params": one_of(ADAPTED),
    "context_size": count(0),
}


def check_hyperparameters(args: Mapping[str, Any], rules: Mapping[str, Rule]) -> None:
    """ValueError/TypeError naming the first invalid argument of ``args`` by its rule in ``rules``; then the
    checks that join two of the shared arguments."""
    for name, value in args.items():
        rules[name](name, value)
    if args.get("learn_fast_lr") and callable(args.get("fast_lr")):
        raise ValueError("learn_fast_lr needs a float fast_lr (the step sizes' start), not a schedule")
    if args.get("learn_fast_lr") and args.get("num_inner_steps") == 0:
        raise ValueError("learn_fast_lr needs num_inner_steps >= 1: with no inner step there is no step size")
    if args.get("adapted_params") == "context" and not args.get("context_size"):
        raise ValueError("adapted_params='context' needs context_size >= 1 (CAVIA's context vector)")
    if args.get("adapted_params", "context") != "context" and args.get("context_size"):
        raise ValueError(
            f"context_size={args['context_size']!r} needs adapted_params='context', got "
            f"adapted_params={args['adapted_params']!r}"
        )


def check_budget(total_timesteps: Any, n_meta_iterations: Any, most_per_iteration: int | None) -> int:
    """``learn``'s transition budget as an int, checked with ``n_meta_iterations``: with no transition budget
    (None), the most that ``n_meta_iterations`` iterations of ``most_per_iteration`` transitions can step. A
    float such as 1e6 is fine, as with SB3's algorithms."""
    if n_meta_iterations is not None and (
        not isinstance(n_meta_iterations, (int, np.integer)) or isinstance(n_meta_iterations, bool)
    ):
        raise TypeError(f"n_meta_iterations must be an integer, got {n_meta_iterations!r}")
    if n_meta_iterations is not None and n_meta_iterations < 1:
        raise ValueError(f"n_meta_iterations must be >= 1, got {n_meta_iterations!r}")
    if total_timesteps is None and most_per_iteration is not None and n_meta_iterations is not None:
        total_timesteps = n_meta_iterations * most_per_iteration
    if not is_real(total_timesteps):
        raise TypeError(f"total_timesteps must be a number, got {total_timesteps!r}")
    if not 1 <= total_timesteps < np.inf:
        raise ValueError(f"total_timesteps must be a finite number >= 1, got {total_timesteps!r}")
    return int(total_timesteps)
