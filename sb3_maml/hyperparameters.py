"""The checks of MAML's constructor arguments, with errors that name the argument: run by the constructor
and again by ``_setup_model``, since ``MAML.load(..., name=value)`` sets attributes without the
constructor."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import torch as th

from sb3_maml.objectives import INNER_LOSSES

BASELINES = ("linear", "value_net")


def is_real(value: Any) -> bool:
    """A real number (Python or numpy, e.g. np.float32), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def dtype_name(dtype: str | th.dtype | None) -> str | None:
    """The name of a floating torch dtype ("bfloat16"), kept as a string so that it saves as one."""
    if dtype is None:
        return None
    candidate = getattr(th, dtype, None) if isinstance(dtype, str) else dtype
    if not isinstance(candidate, th.dtype) or not candidate.is_floating_point:
        raise ValueError(
            f"curvature_dtype must be None or a floating torch dtype (or its name), got {dtype!r}"
        )
    return str(candidate).removeprefix("torch.")


def as_dtype(name: str | None) -> th.dtype | None:
    return None if name is None else getattr(th, name)


def _positive(value: Any) -> bool:
    return is_real(value) and 0 < value < np.inf


def _count(value: Any, low: int) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and bool(value >= low)


# Ranges of the real-valued arguments (a meta-learner's constructor has some of them).
_RANGES: dict[str, Any] = {
    "gamma": lambda v: 0 < v <= 1,
    "gae_lambda": lambda v: 0 <= v <= 1,
    "max_kl": lambda v: 0 < v < np.inf,
    "cg_damping": lambda v: 0 <= v < np.inf,
    "cg_subsample": lambda v: 0 < v <= 1,
    "ls_backtrack_ratio": lambda v: 0 < v < 1,
    "clip_range": lambda v: 0 < v < 1,
    "target_inner_kl": lambda v: 0 < v < np.inf,
    "init_inner_kl_penalty": lambda v: 0 <= v < np.inf,
}
_COUNTS = (
    "meta_batch_size",
    "fast_batch_size",
    "cg_iters",
    "ls_max_steps",
    "vf_epochs",
    "vf_batch_size",
    "n_epochs",
)
_POSITIVE = ("fast_lr_learning_rate", "vf_learning_rate", "learning_rate", "outer_learning_rate")
_BOOLS = ("learn_fast_lr", "adaptive_inner_kl_penalty")
# Arguments that may be a schedule of the remaining progress, as SB3's PPO takes them (rl_zoo3 passes so).
_SCHEDULES = ("learning_rate", "outer_learning_rate", "clip_range")


def check_hyperparameters(args: dict[str, Any]) -> None:
    """ValueError/TypeError naming the first invalid constructor argument among those in ``args`` (MAML's
    and ProMP's share their names: each checks the ones it takes)."""
    for name in _BOOLS:
        if name in args and not isinstance(args[name], (bool, np.bool_)):
            raise TypeError(f"{name} must be a bool, got {args[name]!r}")
    if "fast_lr" in args:
        fast_lr = args["fast_lr"]
        if not callable(fast_lr) and not _positive(fast_lr):
            raise ValueError(f"fast_lr must be a positive finite float or a schedule, got {fast_lr!r}")
        if args.get("learn_fast_lr") and callable(fast_lr):
            raise ValueError("learn_fast_lr needs a float fast_lr (the step sizes' start), not a schedule")
    if args.get("learn_fast_lr") and args.get("num_inner_steps") == 0:
        raise ValueError("learn_fast_lr needs num_inner_steps >= 1: with no inner step there is no step size")
    for name in _POSITIVE:
        if name in args and not (name in _SCHEDULES and callable(args[name])) and not _positive(args[name]):
            raise ValueError(f"{name} must be a positive finite float, got {args[name]!r}")
    for name, low in (("num_inner_steps", 0), *((count, 1) for count in _COUNTS)):
        if name in args and not _count(args[name], low):
            raise ValueError(f"{name} must be an integer >= {low}, got {args[name]!r}")
    for name, ok in _RANGES.items():
        if name in _SCHEDULES and callable(args.get(name)):
            continue
        if name in args and (not is_real(args[name]) or not ok(args[name])):
            raise ValueError(f"{name} has an invalid value {args[name]!r}")
    threads = args.get("torch_threads")
    if threads is not None and not _count(threads, 1):
        raise ValueError(f"torch_threads must be None or an integer >= 1, got {threads!r}")
    if "baseline" in args and args["baseline"] not in BASELINES:
        raise ValueError(f"baseline must be one of {BASELINES}, got {args['baseline']!r}")
    if args.get("valid_baseline") is not None and args["valid_baseline"] not in BASELINES:
        raise ValueError(f"valid_baseline must be None or one of {BASELINES}, got {args['valid_baseline']!r}")
    if "inner_loss" in args and args["inner_loss"] not in INNER_LOSSES:
        raise ValueError(f"inner_loss must be one of {INNER_LOSSES}, got {args['inner_loss']!r}")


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
