"""rllab's linear feature baseline, fitted per task by ridge regression.

V(s_t) = w . [s, s^2, t, t^2, t^3, 1] with t = step / 100 (Duan et al. 2016, as used by MAML and
ProMP). The normal equations are solved in float64 (Cholesky) with a ridge term that starts at 1e-5 and grows
tenfold until the solution is finite; a task whose system stays unsolvable gets the zero baseline.
So degenerate data (all-zero observations, constant returns, a single one-step episode) never gives
NaN or inf, the failure that made pytorch-maml-rl's least-squares baseline blow up.
"""

from __future__ import annotations

import torch as th

_OBS_CLIP = 10.0
_REG_START, _REG_GROWTH, _REG_TRIES = 1e-5, 10.0, 8


def baseline_features(obs: th.Tensor, t: th.Tensor) -> th.Tensor:
    """Features [..., 2 * obs_dim + 4] of observations [..., obs_dim] at steps t [...]."""
    obs = obs.clamp(-_OBS_CLIP, _OBS_CLIP)
    al = (t / 100.0).unsqueeze(-1)
    return th.cat([obs, obs.pow(2), al, al.pow(2), al.pow(3), th.ones_like(al)], dim=-1)


def fit_linear_baseline(features: th.Tensor, targets: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Ridge weights [M, F] per task from features [M, N, F], targets [M, N] and a 0/1 mask [M, N]."""
    # The Gram matrices are accumulated in the features' precision (float32 is 4x faster on the
    # paper's 274 features x 6000 steps per task); the ridge solve runs in float64.
    x = features * mask.unsqueeze(-1)
    xtx = (x.transpose(1, 2) @ x).to(th.float64)
    xty = (x.transpose(1, 2) @ (targets * mask).unsqueeze(-1)).squeeze(-1).to(th.float64)
    eye = th.eye(xtx.shape[-1], dtype=th.float64, device=xtx.device)
    weights = th.zeros_like(xty)
    todo = th.ones(xtx.shape[0], dtype=th.bool, device=xtx.device)
    reg = _REG_START
    for _ in range(_REG_TRIES):
        # Cholesky (the ridge system is symmetric positive definite): batched LU (solve_ex) through
        # MKL hangs with more than one torch thread ("DLASWP parameter 6" errors), Cholesky does not.
        chol, info = th.linalg.cholesky_ex(xtx[todo] + reg * eye)
        solution = th.cholesky_solve(xty[todo].unsqueeze(-1), chol).squeeze(-1)
        ok = (info == 0) & th.isfinite(solution).all(-1)
        idx = th.nonzero(todo).squeeze(1)
        weights[idx[ok]] = solution[ok]
        todo[idx[ok]] = False
        if not todo.any():
            break
        reg *= _REG_GROWTH
    return weights.to(features.dtype)
