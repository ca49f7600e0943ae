"""One TRPO step (Schulman et al. 2015) on a generic objective: conjugate gradient for the natural
gradient direction, a step scaled to the trust region, a backtracking line search.

Our own conjugate gradient rather than sb3_contrib's ``conjugate_gradient_solver``: that one starts
from random noise drawn from the global torch RNG, so the sampled actions would depend on the solver,
and for a zero gradient it returns the noise as a step. Starting from x = 0 (as Schulman's
modular_rl) is deterministic and gives x = 0 for b = 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch as th


def conjugate_gradient(
    matvec: Callable[[th.Tensor], th.Tensor], b: th.Tensor, max_iter: int = 10, residual_tol: float = 1e-10
) -> tuple[th.Tensor, th.Tensor]:
    """Approximately solve A x = b for symmetric positive-definite A given by ``matvec``.

    Returns x and A x; the latter is accumulated from the iterations' products (x = sum alpha_k p_k),
    which saves TRPO the extra product for the step length.
    """
    x, ax = th.zeros_like(b), th.zeros_like(b)
    r = b.clone()
    p = b.clone()
    r_dot_r = r @ r
    for _ in range(max_iter):
        if r_dot_r <= residual_tol:
            break
        ap = matvec(p)
        alpha = r_dot_r / (p @ ap)
        x = x + alpha * p
        ax = ax + alpha * ap
        r = r - alpha * ap
        new_r_dot_r = r @ r
        p = r + (new_r_dot_r / r_dot_r) * p
        r_dot_r = new_r_dot_r
    return x, ax


@dataclass
class TRPOResult:
    """What one step did; ``params`` is the new parameter vector (the old one if rejected).

    ``nonfinite_trials`` counts the line-search trial points whose loss or KL was NaN or inf;
    ``nonfinite`` is True when a NaN or inf appeared anywhere in the step (loss, gradient, search
    direction or a trial point).
    """

    params: th.Tensor
    accepted: bool
    loss_before: float
    loss_after: float
    kl: float
    line_search_steps: int
    reason: str
    nonfinite_trials: int = 0
    nonfinite: bool = False


def trpo_step(
    params: th.Tensor,
    loss_before: float,
    gradient: th.Tensor,
    kl_hvp: Callable[[th.Tensor], th.Tensor],
    loss_and_kl: Callable[[th.Tensor], tuple[float, float]],
    max_kl: float,
    cg_iters: int = 10,
    cg_damping: float = 1e-5,
    ls_max_steps: int = 15,
    ls_backtrack_ratio: float = 0.8,
    release_curvature: Callable[[], None] | None = None,
) -> TRPOResult:
    """Minimize a loss within mean KL <= max_kl from ``params``.

    The step is accepted only if the loss decreases and the KL is at most ``max_kl``; otherwise, and
    whenever a NaN or inf appears (loss, gradient, direction, trial point), the old ``params`` are
    returned with ``accepted=False`` and the reason. ``release_curvature`` is called once the
    direction is known (the line search needs no Hessian: its graphs can be freed).
    """
    params = params.detach()

    def reject(
        reason: str, steps: int = 0, loss: float = float("nan"), kl: float = float("nan"), trials: int = 0
    ) -> TRPOResult:
        nonfinite = "non-finite" in reason or trials > 0
        return TRPOResult(params, False, loss_before, loss, kl, steps, reason, trials, nonfinite)

    if not (th.isfinite(th.as_tensor(loss_before)) and th.isfinite(gradient).all()):
        return reject("non-finite loss or gradient")
    gradient = gradient.detach()

    def damped_hvp(v: th.Tensor) -> th.Tensor:
        return kl_hvp(v).detach() + cg_damping * v

    direction, h_direction = conjugate_gradient(damped_hvp, gradient, max_iter=cg_iters)
    shs = 0.5 * (direction @ h_direction)
    if release_curvature is not None:
        release_curvature()
    if not (th.isfinite(direction).all() and th.isfinite(shs)):
        return reject("non-finite search direction")
    if shs <= 0:
        return reject("degenerate search direction")
    full_step = direction * th.sqrt(shs / max_kl).reciprocal()

    step_size = 1.0
    loss, kl = float("nan"), float("nan")
    nonfinite_trials = 0
    for step in range(1, ls_max_steps + 1):
        candidate = params - step_size * full_step
        loss, kl = loss_and_kl(candidate)
        finite = bool(th.isfinite(th.tensor([loss, kl])).all())
        nonfinite_trials += not finite
        if finite and loss < loss_before and kl <= max_kl:
            return TRPOResult(
                candidate,
                True,
                loss_before,
                loss,
                kl,
                step,
                "accepted",
                nonfinite_trials,
                nonfinite_trials > 0,
            )
        step_size *= ls_backtrack_ratio
    if nonfinite_trials == ls_max_steps:
        reason = "line search: every trial point had a non-finite loss or KL"
    elif nonfinite_trials:
        reason = f"line search found no improving step within max_kl ({nonfinite_trials} non-finite trials)"
    else:
        reason = "line search found no improving step within max_kl"
    return reject(reason, ls_max_steps, loss, kl, nonfinite_trials)
