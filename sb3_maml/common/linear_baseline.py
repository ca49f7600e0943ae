"""rllab's linear feature baseline, fitted per task by ridge regression.

V(s_t) = w . [s, s^2, t, t^2, t^3, 1] with t = step / 100 (Duan et al. 2016, as used by MAML and
ProMP). The normal equations are solved in float64 (Cholesky) with the smallest ridge term of 1e-5,
1e-4, ..., 100 that gives a finite solution; a task whose system stays unsolvable gets the zero baseline.
So degenerate data (all-zero observations, constant returns, a single one-step episode) never gives
NaN or inf, the failure that made pytorch-maml-rl's least-squares baseline blow up.

The normal equations come from one Gram matrix per task of [features, target] over the task's valid
rows: X^T X and X^T y in one matrix product, accumulated as accurately as X^T X (a separate
matrix-vector product X^T y accumulates with ~7x the rounding error, which the ill-conditioned ridge
system amplifies into the fitted values).

Every task's rows, Gram matrix, weights and values start on a 64-byte boundary (``_task_buffers``), as
they would alone: MKL's matrix kernels round differently on an address of another alignment, so a task's
fit would otherwise depend on its place in the batch, and a data-parallel rank (which fits its block of
tasks) would not give one rank's run.
"""

from __future__ import annotations

import torch as th

_OBS_CLIP = 10.0
RIDGES = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def baseline_features(obs: th.Tensor, t: th.Tensor) -> th.Tensor:
    """Features [..., 2 * obs_dim + 4] of observations [..., obs_dim] at steps t [...]."""
    features = th.empty(*obs.shape[:-1], 2 * obs.shape[-1] + 4, dtype=_dtype(obs, t), device=obs.device)
    _write_features(obs, t, features)
    return features


def fit_linear_baseline(features: th.Tensor, targets: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Ridge weights [M, F] per task from features [M, N, F], targets [M, N] and a 0/1 mask [M, N]."""
    dtype = th.promote_types(features.dtype, targets.dtype)
    n_tasks, n_rows, n_features = features.shape
    system = _task_buffers(n_tasks, n_rows, n_features + 1, dtype, features.device)
    th.cat([features, targets.unsqueeze(-1)], dim=-1, out=system)
    counts = _packed_counts(mask)
    if counts is None:
        system.mul_(mask.unsqueeze(-1))
        counts = [mask.shape[1]] * mask.shape[0]
    return _fit_system(system, counts).to(features.dtype)


def linear_baseline_values(obs: th.Tensor, t: th.Tensor, targets: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Baseline values [M, N] fitted to targets [M, N] from observations [M, N, obs_dim] at steps t
    [M, N] under a packed mask [M, N] (each task's valid rows first), 0 on padding (a view of padded
    rows, ``_task_buffers``): the fit and the
    prediction of ``fit_linear_baseline`` with the features built once, on valid rows only, beside the
    targets in one buffer."""
    counts = _packed_counts(mask)
    if counts is None:
        raise ValueError("linear_baseline_values needs a packed mask: each task's valid rows first")
    n_tasks, n_rows, d = obs.shape
    # Rows past a task's count stay uninitialized: nothing reads them.
    system = _task_buffers(n_tasks, n_rows, 2 * d + 5, _dtype(obs, t), obs.device)
    for m, n in enumerate(counts):
        _write_features(obs[m, :n], t[m, :n], system[m, :n, :-1])
        system[m, :n, -1] = targets[m, :n]
    fitted = _fit_system(system, counts)
    weights = _task_buffers(n_tasks, 1, fitted.shape[1], system.dtype, system.device)[:, 0].copy_(fitted)
    values = _task_buffers(n_tasks, n_rows, 1, system.dtype, system.device)[..., 0].zero_()
    for m, n in enumerate(counts):
        th.mv(system[m, :n, :-1], weights[m], out=values[m, :n])
    return values


def _task_buffers(n_tasks: int, n_rows: int, width: int, dtype: th.dtype, device: th.device) -> th.Tensor:
    """An uninitialized [n_tasks, n_rows, width] view of a padded buffer whose tasks each start a multiple
    of 64 bytes from its base (torch's CPU allocator aligns the base to 64 bytes): the alignment a task's
    own buffer would have. Not contiguous where padded: callers index it, never ``view`` it."""
    per_block = max(64 // th.empty((), dtype=dtype).element_size(), 1)
    stride = -(-n_rows * width // per_block) * per_block
    buffer = th.empty(n_tasks, stride, dtype=dtype, device=device)
    return buffer[:, : n_rows * width].unflatten(1, (n_rows, width))


def _dtype(obs: th.Tensor, t: th.Tensor) -> th.dtype:
    return th.promote_types(obs.dtype, th.result_type(t, 100.0))


def _write_features(obs: th.Tensor, t: th.Tensor, out: th.Tensor) -> None:
    """[clip(obs), clip(obs)^2, al, al^2, al^3, 1] with al = t / 100, written in place into ``out``
    (no clipped copy, no square copy, no concatenation)."""
    d = obs.shape[-1]
    al = (t / 100.0).unsqueeze(-1).to(out.dtype)
    clipped = out[..., :d]
    th.clamp(obs.to(out.dtype), -_OBS_CLIP, _OBS_CLIP, out=clipped)
    th.pow(clipped, 2, out=out[..., d : 2 * d])
    out[..., 2 * d : 2 * d + 1] = al
    out[..., 2 * d + 1 : 2 * d + 2] = al.pow(2)
    out[..., 2 * d + 2 : 2 * d + 3] = al.pow(3)
    out[..., 2 * d + 3] = 1.0


def _packed_counts(mask: th.Tensor) -> list[int] | None:
    """Each task's number of valid rows if the 0/1 mask [M, N] has them first (packed batches and
    all-ones masks do), else None."""
    counts = mask.sum(1).long()
    packed = th.arange(mask.shape[1], device=mask.device) < counts.unsqueeze(1)
    return counts.tolist() if th.equal(mask, packed.to(mask.dtype)) else None


def _fit_system(system: th.Tensor, counts: list[int]) -> th.Tensor:
    """Float64 ridge weights [M, F] of the system [M, N, F + 1] = [features, target] on each task's
    first ``counts`` rows."""
    n_tasks, _, width = system.shape
    # The Gram matrices are accumulated in the features' precision (float32 is 4x faster on the
    # paper's 274 features x 6000 steps per task); the ridge solve runs in float64.
    gram = _task_buffers(n_tasks, width, width, system.dtype, system.device)
    for m, n in enumerate(counts):
        th.matmul(system[m, :n].mT, system[m, :n], out=gram[m])
    gram = gram.to(th.float64)
    return ridge_solve(gram[:, :-1, :-1], gram[:, :-1, -1])


def ridge_solve(xtx: th.Tensor, xty: th.Tensor) -> th.Tensor:
    """Solutions [M, F] of (xtx + r I) w = xty (float64, [M, F, F] and [M, F]) with each task's smallest
    ridge r of RIDGES that gives a finite solution; 0 for a task that has none."""
    n_tasks = xtx.shape[0]
    ridges = th.tensor(RIDGES, dtype=th.float64, device=xtx.device)
    weights = th.zeros_like(xty)
    # Bisection for each task's smallest working ridge in RIDGES (a larger ridge only makes the system
    # better conditioned): 3-4 factorizations per task where trying them in turn takes up to 8.
    lo = th.zeros(n_tasks, dtype=th.long, device=xtx.device)
    hi = th.full_like(lo, len(RIDGES))  # the smallest ridge known to work; len(RIDGES): none yet
    while (todo := th.nonzero(lo < hi).squeeze(1)).numel():
        mid = (lo[todo] + hi[todo]) // 2
        # Cholesky (the ridge system is symmetric positive definite): batched LU (solve_ex) through
        # MKL hangs with more than one torch thread ("DLASWP parameter 6" errors), Cholesky does not.
        ridged = xtx[todo]  # a copy
        ridged.diagonal(dim1=-2, dim2=-1).add_(ridges[mid].unsqueeze(-1))
        chol, info = th.linalg.cholesky_ex(ridged)
        factored = th.nonzero(info == 0).squeeze(1)  # only these are solved: a failed factor is never used
        solution = th.cholesky_solve(xty[todo[factored]].unsqueeze(-1), chol[factored]).squeeze(-1)
        finite = th.isfinite(solution).all(-1)
        solved = th.zeros_like(todo, dtype=th.bool)
        solved[factored[finite]] = True
        weights[todo[solved]] = solution[finite]
        hi[todo[solved]] = mid[solved]
        lo[todo[~solved]] = mid[~solved] + 1
    return weights
