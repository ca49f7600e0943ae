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


# What check_hyperparameters reads: the constructor's arguments, which are also the model's attributes.
HYPERPARAMETERS = (
    "fast_lr", "learn_fast_lr", "fast_lr_learning_rate", "num_inner_steps", "meta_batch_size",
    "fast_batch_size", "gamma", "gae_lambda", "max_kl",
    "cg_iters", "cg_damping", "ls_max_steps", "ls_backtrack_ratio", "inner_loss", "baseline",
    "valid_baseline", "vf_learning_rate", "vf_epochs", "vf_batch_size", "cg_subsample", "torch_threads",
)  # fmt: skip


def check_hyperparameters(args: dict[str, Any]) -> None:
    """ValueError/TypeError naming the first invalid constructor argument."""
    fast_lr = args["fast_lr"]
    if not callable(fast_lr) and not (is_real(fast_lr) and 0 < fast_lr < np.inf):
        raise ValueError(f"fast_lr must be a positive finite float or a schedule, got {fast_lr!r}")
    if not isinstance(args["learn_fast_lr"], (bool, np.bool_)):
        raise TypeError(f"learn_fast_lr must be a bool, got {args['learn_fast_lr']!r}")
    if args["learn_fast_lr"] and callable(fast_lr):
        raise ValueError("learn_fast_lr needs a float fast_lr (the step sizes' start), not a schedule")
    if args["learn_fast_lr"] and args["num_inner_steps"] == 0:
        raise ValueError("learn_fast_lr needs num_inner_steps >= 1: with no inner step there is no step size")
    meta_lr = args["fast_lr_learning_rate"]
    if not (is_real(meta_lr) and 0 < meta_lr < np.inf):
        raise ValueError(f"fast_lr_learning_rate must be a positive finite float, got {meta_lr!r}")
    counts = ("meta_batch_size", "fast_batch_size", "cg_iters", "ls_max_steps", "vf_epochs", "vf_batch_size")
    for name in ("num_inner_steps", *counts):
        value, low = args[name], 0 if name == "num_inner_steps" else 1
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    checks = {
        "gamma": lambda v: 0 < v <= 1,
        "gae_lambda": lambda v: 0 <= v <= 1,
        "max_kl": lambda v: 0 < v < np.inf,
        "cg_damping": lambda v: 0 <= v < np.inf,
        "cg_subsample": lambda v: 0 < v <= 1,
        "ls_backtrack_ratio": lambda v: 0 < v < 1,
    }
    for name, ok in checks.items():
        value = args[name]
        if not is_real(value) or not ok(value):
            raise ValueError(f"{name} has an invalid value {value!r}")
    threads = args["torch_threads"]
    if threads is not None and (
        not isinstance(threads, (int, np.integer)) or isinstance(threads, bool) or threads < 1
    ):
        raise ValueError(f"torch_threads must be None or an integer >= 1, got {threads!r}")
    if args["baseline"] not in BASELINES:
        raise ValueError(f"baseline must be one of {BASELINES}, got {args['baseline']!r}")
    if args["valid_baseline"] is not None and args["valid_baseline"] not in BASELINES:
        raise ValueError(f"valid_baseline must be None or one of {BASELINES}, got {args['valid_baseline']!r}")
    vf_lr = args["vf_learning_rate"]
    if not (is_real(vf_lr) and 0 < vf_lr < np.inf):
        raise ValueError(f"vf_learning_rate must be a positive finite float, got {vf_lr!r}")
    if args["inner_loss"] not in INNER_LOSSES:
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
