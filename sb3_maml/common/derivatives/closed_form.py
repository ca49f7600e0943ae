"""Exact gradients, Hessian-vector and Fisher-vector products of the batched MLP Gaussian policy, by hand.

Why: the outer TRPO step runs ``cg_iters`` conjugate-gradient iterations, each needing two inner-loss
Hessian-vector products (through the adaptation) and a Fisher-vector product over every state of the
meta-batch. Through autograd these are double-backward passes on graphs kept from the inner step: the
graphs hold every intermediate (most of a meta-iteration's memory) and the double backward spends a
third of its time on elementwise bookkeeping. For an MLP of ``Linear`` layers and ReLU / Tanh /
Identity activations (the paper's policy), the same products follow in closed form from Pearlmutter's
R-operator (forward-over-reverse differentiation) applied to the per-task batched forward, on the
layer outputs alone. This is the closed-form implementation of ``Derivatives`` (``interface``; autograd is
the other); the tests check one against the other and against finite differences.

Notation, per task (row-vector convention, x_0 = observations): linear layers z = x W^T + b,
activations x = phi(z), mean mu = last output; log-stds s; z_a = (a - mu_a) / sigma_a. A loss
sum_t l_t(log pi(a_t | s_t)) enters through l'_t and l''_t, with

    d lp / d mu = e = (a - mu) / sigma^2,        d lp / d s = q = z^2 - 1,
    R{e} = -R{mu} / sigma^2 - 2 e v_s,           R{q} = -2 e R{mu} - 2 (q + 1) v_s,

for a direction v (R{.} the directional derivative). The gradient is the usual backward pass from
d mu = l' e; the Hessian-vector product runs R through the forward pass, then through that backward
pass (R{d mu} = l'' R{lp} e + l' R{e}), using the backward signals kept from the gradient pass.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import torch as th
from torch import nn

from sb3_maml.common.batch import Batch
from sb3_maml.common.derivatives.interface import Gradient
from sb3_maml.common.losses import StepLoss
from sb3_maml.common.mlp_plan import ContextStep, LinearStep, layer_plan
from sb3_maml.common.policies import MAMLPolicy, gaussian_log_prob

# The activations of the closed form: their first and second derivatives are functions of their output.
_ACTIVATIONS = {nn.ReLU: "relu", nn.Tanh: "tanh", nn.Identity: "identity"}
# Rows (tasks x steps) processed at once: bounds the temporaries of a product to ~6.5 MB per
# 100-unit layer without making the batched matrix products small.
CHUNK_ROWS = 1 << 14


def _slope(kind: str, x: th.Tensor, slope: th.Tensor) -> th.Tensor:
    """phi'(z) * x, in place (every caller owns x). For ReLU ``slope`` is the activation's output y
    and this is ATen's ReLU backward (x where y > 0): one pass, no stored mask; for tanh, 1 - y^2."""
    if kind == "relu":
        return th.ops.aten.threshold_backward.grad_input(x, slope, 0.0, grad_input=x)
    return x.mul_(slope)


@dataclass
class _Op:
    kind: str  # "linear", "context" or an activation name
    weight: int = -1  # indices of a linear op's parameters (a context op's: weight) in the flat layout
    bias: int = -1


@dataclass
class Linearization:
    """One chunk of tasks at given parameters: what the products read.

    ``inputs[j]``: the input of linear op j; ``slopes[j]``: what gives phi' of activation op j (see
    ``_slope``; None for the identity); for the Hessian also ``deltas[j]``, the backward signal at
    the output of linear op j > 0, and ``bends[j]``, that at the output of a tanh times its phi'';
    then the Gaussian's per-step quantities and the loss derivatives l', l'' (the Fisher's per-step
    ``weight`` instead).
    """

    tasks: slice
    params: list[th.Tensor]
    inputs: list[th.Tensor | None]
    slopes: list[th.Tensor | None]
    inv_var: th.Tensor
    weight: th.Tensor | None = None
    deltas: list[th.Tensor | None] | None = None
    bends: list[th.Tensor | None] | None = None
    e: th.Tensor | None = None
    q: th.Tensor | None = None
    d1: th.Tensor | None = None
    d2: th.Tensor | None = None

    def to(self, dtype: th.dtype | None) -> Linearization:
        """A copy in ``dtype`` (products then run in it), or this one for None."""
        if dtype is None or dtype == self.inv_var.dtype:
            return self

        copies: dict[int, th.Tensor] = {}  # one copy per tensor: a ReLU's slope is also an input

        def cast(x: Any) -> Any:
            if isinstance(x, th.Tensor):
                if id(x) not in copies:
                    copies[id(x)] = x.to(dtype)
                return copies[id(x)]
            return [cast(v) for v in x] if isinstance(x, list) else x

        return Linearization(**{f.name: cast(getattr(self, f.name)) for f in fields(self)})


class MLPDerivatives:
    """Derivatives of ``sum_t l_t(log pi_theta_m(a_t | s_t))`` per task m, and Gauss-Newton Fisher
    products, for a ``MAMLPolicy`` whose actor is an MLP of ``Linear`` layers and ReLU / Tanh /
    Identity activations. ``for_policy`` returns None for any other policy. Parameters are the flat
    per-task layout of ``MAMLPolicy``, [M, P]; observations [M, N, ...], actions [M, N, A].

    Only the layer inputs and activation slopes are kept between products (no autograd graph); every
    product runs over chunks of tasks, so its temporaries stay bounded, with in-place updates.
    """

    closed_form = True

    def __init__(self, policy: MAMLPolicy, ops: list[_Op]) -> None:
        self.sizes = list(policy.actor_sizes)
        self.shapes = [tuple(s) for s in policy.actor_shapes]
        self.log_std = policy.actor_names.index("log_std")
        self.log_std_slice = policy.log_std_slice
        self.ops = ops

    @classmethod
    def for_policy(cls, policy: MAMLPolicy) -> MLPDerivatives | None:
        plan = layer_plan(policy, policy.actor_names)
        if plan is None:
            return None
        ops = []
        for step in plan:
            if isinstance(step, LinearStep):
                ops.append(_Op("linear", step.weight, step.bias))
            elif isinstance(step, ContextStep):
                ops.append(_Op("context", step.context))
            elif type(step) in _ACTIVATIONS:
                ops.append(_Op(_ACTIVATIONS[type(step)]))
            else:
                return None
        first = 1 if ops and ops[0].kind == "context" else 0
        if len(ops) <= first or ops[first].kind != "linear" or any(op.kind == "context" for op in ops[1:]):
            return None
        return cls(policy, ops)

    @property
    def _first_linear(self) -> int:
        return 1 if self.ops[0].kind == "context" else 0

    def _after_context(self, j: int) -> bool:
        """Whether linear op j reads the context: its input's last columns are phi (CAVIA)."""
        return j == 1 and self.ops[0].kind == "context"

    # --- layout ----------------------------------------------------------------------------------
    def _split(self, flat: th.Tensor) -> list[th.Tensor]:
        m = flat.shape[0]
        flat = flat.contiguous()  # an expanded vector (stride 0) would slow the batched products
        return [p.reshape(m, *s) for p, s in zip(flat.split(self.sizes, dim=1), self.shapes, strict=True)]

    def _join(self, parts: list[th.Tensor | None], like: th.Tensor) -> th.Tensor:
        """The flat [m, P] layout of per-group results, zeros for the groups left None (skipped)."""
        m = like.shape[0]
        return th.cat(
            [
                like.new_zeros(m, n) if p is None else p.reshape(m, -1)
                for p, n in zip(parts, self.sizes, strict=True)
            ],
            dim=1,
        )

    def _groups(self, flat: th.Tensor | None) -> list[bool]:
        """Per parameter group, whether ``flat`` ([P] or [M, P]; None: all groups) is nonzero in it."""
        if flat is None:
            return [True] * len(self.sizes)
        return th.stack([g.any() for g in flat.split(self.sizes, dim=-1)]).tolist()  # one device sync

    def _needed_below(self, wanted: list[bool]) -> list[bool]:
        """For each op j, whether a wanted group belongs to an op before it (else a backward may stop)."""
        needed, seen = [], False
        for op in self.ops:
            needed.append(seen)
            if op.kind == "linear":
                seen = seen or wanted[op.weight] or wanted[op.bias]
            elif op.kind == "context":
                seen = seen or wanted[op.weight]
        return needed

    @staticmethod
    def _chunks(n_tasks: int, n_rows: int) -> list[slice]:
        size = max(1, CHUNK_ROWS // max(n_rows, 1))
        return [slice(i, min(i + size, n_tasks)) for i in range(0, n_tasks, size)]

    # --- the passes ------------------------------------------------------------------------------
    def _forward(
        self, params: list[th.Tensor], obs: th.Tensor, hessian: bool
    ) -> tuple[th.Tensor, list[th.Tensor | None], list[th.Tensor | None], list[th.Tensor | None]]:
        """The mean, the linear ops' inputs, the activations' slopes and (for the Hessian) phi''."""
        n = len(self.ops)
        inputs: list[th.Tensor | None] = [None] * n
        slopes: list[th.Tensor | None] = [None] * n
        second: list[th.Tensor | None] = [None] * n
        x = obs
        for j, op in enumerate(self.ops):
            if op.kind == "linear":
                inputs[j] = x
                x = th.baddbmm(params[op.bias].unsqueeze(1), x, params[op.weight].transpose(1, 2))
            elif op.kind == "context":
                phi = params[op.weight].unsqueeze(1)  # [m, 1, C]
                x = th.cat([x, phi.expand(-1, x.shape[1], -1)], dim=-1)
            elif op.kind == "relu":
                x = th.relu(x)
                slopes[j] = x  # phi' = [x > 0], applied by _slope; x is the next op's input anyway
            elif op.kind == "tanh":
                x = th.tanh(x)
                slope = 1 - x * x
                slopes[j] = slope
                if hessian:
                    second[j] = -2 * x * slope
        return x, inputs, slopes, second

    def _backward(
        self,
        lin: Linearization,
        delta: th.Tensor,
        out: list[th.Tensor | None],
        second: list[th.Tensor | None] | None = None,
        wanted: list[bool] | None = None,
    ) -> None:
        """Write d/d(weights, biases) of sum_t <delta_t, mu_t> into ``out`` (``delta`` is consumed);
        with ``second`` (phi''), keep in ``lin`` the signals the Hessian product reads. Only the groups
        ``wanted`` (default all) are written, and without ``second`` the pass stops above the lowest."""
        wanted = wanted or [True] * len(self.sizes)
        below = self._needed_below(wanted)
        for j in range(len(self.ops) - 1, -1, -1):
            op = self.ops[j]
            if op.kind == "linear":
                x = lin.inputs[j]
                assert x is not None  # _forward keeps the input of every linear op
                if second is not None and j > 0:
                    assert lin.deltas is not None  # with ``second``, a Hessian linearization (gradient)
                    lin.deltas[j] = delta
                if wanted[op.weight]:
                    out[op.weight] = th.bmm(delta.transpose(1, 2), x)
                if wanted[op.bias]:
                    out[op.bias] = delta.sum(1)
                if second is None and not below[j]:
                    return
                if self._after_context(j):  # only the context's columns: the observations are no parameter
                    delta = th.bmm(delta, lin.params[op.weight][:, :, -self._context_size(lin) :])
                elif j > 0:
                    delta = th.bmm(delta, lin.params[op.weight])
            elif op.kind == "context":
                if wanted[op.weight]:
                    out[op.weight] = delta.sum(1)
            elif (slope := lin.slopes[j]) is not None:
                if second is not None and (bend := second[j]) is not None:
                    assert lin.bends is not None  # with ``second``, a Hessian linearization (gradient)
                    lin.bends[j] = delta * bend
                delta = _slope(op.kind, delta, slope)

    def _r_forward(
        self, lin: Linearization, direction: list[th.Tensor], keep: bool, live: list[bool]
    ) -> tuple[th.Tensor, list[th.Tensor | None]]:
        """R{mu} along ``direction`` (R{obs} = 0) and, with ``keep``, R of the inputs of the linear
        ops after the first and of the tanh activations (what the R-backward pass reads). Groups not
        ``live`` (zero in the direction) are skipped; an R that is zero so far is carried as None."""
        kept: list[th.Tensor | None] = [None] * len(self.ops)
        r: th.Tensor | None = None
        for j, op in enumerate(self.ops):
            if op.kind == "context":  # R of the input is [0, R{phi}]: kept as R{phi} [m, 1, C]
                r = direction[op.weight].unsqueeze(1) if live[op.weight] else None
            elif op.kind == "linear":
                if keep:
                    kept[j] = r
                x = lin.inputs[j]
                assert x is not None  # _forward keeps the input of every linear op
                bias = direction[op.bias].unsqueeze(1)
                own: th.Tensor | None = None
                if live[op.weight]:
                    own = th.baddbmm(bias, x, direction[op.weight].transpose(1, 2))
                elif live[op.bias]:
                    own = bias.expand(-1, x.shape[1], -1).clone()
                if self._after_context(j):
                    if r is not None:  # + R{phi} W_phi^T on every row
                        term = th.bmm(r, lin.params[op.weight][:, :, -r.shape[-1] :].transpose(1, 2))
                        own = term.expand(-1, x.shape[1], -1).clone() if own is None else own.add_(term)
                    r = own
                elif r is None:
                    r = own
                else:
                    weight = lin.params[op.weight].transpose(1, 2)
                    r = th.bmm(r, weight) if own is None else own.baddbmm_(r, weight)
            elif (slope := lin.slopes[j]) is not None and r is not None:
                if keep and op.kind == "tanh":
                    kept[j] = r
                    r = r * slope
                else:
                    r = _slope(op.kind, r, slope)
        if r is None:  # a direction on the log-stds alone
            x = lin.inputs[self._first_linear]
            assert x is not None  # _forward keeps the input of every linear op
            r = x.new_zeros(x.shape[0], x.shape[1], lin.inv_var.shape[-1])
        return r, kept

    def _r_backward(
        self,
        lin: Linearization,
        direction: list[th.Tensor],
        r_inputs: list[th.Tensor | None],
        r_delta: th.Tensor,
        live: list[bool],
        wanted: list[bool],
    ) -> list[th.Tensor | None]:
        """R of the gradient pass: the parameter gradients' derivatives along ``direction``, for the
        ``wanted`` groups only (None elsewhere), stopping above the lowest; ``live`` as ``_r_forward``."""
        out: list[th.Tensor | None] = [None] * len(self.sizes)
        below = self._needed_below(wanted)
        for j in range(len(self.ops) - 1, -1, -1):
            op = self.ops[j]
            if op.kind == "linear":
                x = lin.inputs[j]
                assert x is not None  # _forward keeps the input of every linear op
                grad_w = th.bmm(r_delta.transpose(1, 2), x) if wanted[op.weight] else None
                if wanted[op.bias]:
                    out[op.bias] = r_delta.sum(1)
                if self._after_context(j):
                    # R{x} = [0, R{phi}]: delta^T R{x} only on the context's columns, and R of the signal
                    # reaching phi, R{delta} W_phi + delta R{W_phi}.
                    assert lin.deltas is not None
                    delta, r_phi = lin.deltas[j], r_inputs[j]
                    assert delta is not None
                    c = self._context_size(lin)
                    if grad_w is not None and r_phi is not None:
                        grad_w[:, :, -c:].baddbmm_(delta.sum(1, keepdim=True).transpose(1, 2), r_phi)
                    out[op.weight] = grad_w
                    if not below[j]:
                        break
                    w_phi, r_w_phi = lin.params[op.weight][:, :, -c:], direction[op.weight][:, :, -c:]
                    if live[op.weight]:
                        r_delta = th.bmm(delta, r_w_phi).baddbmm_(r_delta, w_phi)
                    else:
                        r_delta = th.bmm(r_delta, w_phi)
                elif j > 0:
                    # Kept for the linear ops after the first: deltas by gradient, R inputs by _r_forward.
                    assert lin.deltas is not None
                    delta, r_x = lin.deltas[j], r_inputs[j]
                    assert delta is not None
                    if grad_w is not None and r_x is not None:
                        grad_w.baddbmm_(delta.transpose(1, 2), r_x)
                    out[op.weight] = grad_w
                    if not below[j]:
                        break
                    if live[op.weight]:
                        r_delta = th.bmm(delta, direction[op.weight]).baddbmm_(r_delta, lin.params[op.weight])
                    else:
                        r_delta = th.bmm(r_delta, lin.params[op.weight])
                else:
                    out[op.weight] = grad_w
            elif op.kind == "context":
                if wanted[op.weight]:
                    out[op.weight] = r_delta.sum(1)
            elif (slope := lin.slopes[j]) is not None:
                r_delta = _slope(op.kind, r_delta, slope)
                assert lin.bends is not None  # a Hessian linearization (gradient with keep)
                if (bend := lin.bends[j]) is not None and (r_x := r_inputs[j]) is not None:
                    r_delta = r_delta.addcmul_(bend, r_x)
        return out

    def _context_size(self, lin: Linearization) -> int:
        return lin.params[self.ops[0].weight].shape[-1]

    def _log_std(self, params: list[th.Tensor]) -> th.Tensor:
        return params[self.log_std].unsqueeze(1)  # [m, 1, A]

    # --- public ----------------------------------------------------------------------------------
    def gradient(
        self,
        flat: th.Tensor,
        batch: Batch,
        loss: StepLoss,
        keep: bool = False,
        outputs: th.Tensor | None = None,
    ) -> Gradient:
        """Per-task gradient [M, P] of ``loss`` (its l', l'' per step from ``loss.step_derivatives``),
        the pass's log-probabilities and means; with ``keep`` the loss's Hessian product there. With
        ``outputs`` (bool [P]) only those entries, 0 elsewhere: the groups left out are not computed."""
        wanted = self._groups(outputs)
        grads, kept, means, log_probs = [], [], [], []
        obs = batch.obs.reshape(batch.obs.shape[0], batch.obs.shape[1], -1).to(flat.dtype)
        actions = batch.actions
        for tasks in self._chunks(flat.shape[0], obs.shape[1]):
            params = self._split(flat[tasks])
            mean, inputs, slopes, second = self._forward(params, obs[tasks], hessian=keep)
            means.append(mean)
            log_std = self._log_std(params)
            inv_var = th.exp(-2 * log_std)
            e = (actions[tasks] - mean) * inv_var
            q = (actions[tasks] - mean) * e - 1
            # The policy's own formula, so that a ratio against log-probabilities computed elsewhere
            # (the line search's) is exactly 1 at the same parameters.
            log_prob = gaussian_log_prob(mean, log_std.squeeze(1), actions[tasks])
            log_probs.append(log_prob)
            d1, d2 = loss.step_derivatives(log_prob, tasks)
            n = len(self.ops)
            lin = Linearization(
                tasks, params, inputs, slopes, inv_var, None, [None] * n, [None] * n, e, q, d1, d2
            )
            out: list[th.Tensor | None] = [None] * len(self.sizes)
            self._backward(lin, d1.unsqueeze(-1) * e, out, second if keep else None, wanted)
            if wanted[self.log_std]:
                out[self.log_std] = (d1.unsqueeze(-1) * q).sum(1)
            grads.append(self._join(out, mean))
            if keep:
                kept.append(lin)
        curvature = HessianProduct(self, kept) if keep else None
        grad = th.cat(grads) if outputs is None else th.cat(grads).mul_(outputs)
        return Gradient(grad, th.cat(log_probs), th.cat(means), curvature)

    def mean(self, flat: th.Tensor, obs: th.Tensor) -> th.Tensor:
        """The action means [M, N, A] under ``flat``, chunk by chunk (bounded temporaries)."""
        obs = obs.reshape(obs.shape[0], obs.shape[1], -1).to(flat.dtype)
        chunks = self._chunks(flat.shape[0], obs.shape[1])
        return th.cat([self._forward(self._split(flat[t]), obs[t], hessian=False)[0] for t in chunks])

    def hvp(
        self, linearizations: list[Linearization], vectors: th.Tensor, outputs: th.Tensor | None = None
    ) -> th.Tensor:
        """Per-task Hessian of the ``gradient``'s loss at its parameters times vectors [M, P], computed
        in the linearizations' dtype (see ``Linearization.to``) and returned in the vectors'. The
        parameter groups where ``vectors`` are zero and, with ``outputs`` (bool [P]; the result is 0
        elsewhere), those not asked for are skipped: what an inner step that adapts a block costs."""
        live, wanted = self._groups(vectors), self._groups(outputs)
        chunks = []
        for lin in linearizations:
            direction = self._split(vectors[lin.tasks].to(lin.inv_var.dtype))
            r_mu, r_inputs = self._r_forward(lin, direction, keep=True, live=live)
            v_s = self._log_std(direction)
            e, q, d1 = lin.e, lin.q, lin.d1
            assert e is not None and q is not None and d1 is not None  # a Hessian linearization (gradient)
            d1 = d1.unsqueeze(-1)
            r_delta = d1 * (-r_mu * lin.inv_var - 2 * e * v_s)  # l' R{e}
            hv_s = (d1 * (-2 * e * r_mu - 2 * (q + 1) * v_s)).sum(1)  # sum_t l' R{q}
            if lin.d2 is not None:
                r_lp = (lin.d2 * ((e * r_mu).sum(-1) + (q * v_s).sum(-1))).unsqueeze(-1)  # l'' R{lp}
                r_delta = r_delta + r_lp * e
                hv_s = hv_s + (r_lp * q).sum(1)
            out = self._r_backward(lin, direction, r_inputs, r_delta, live, wanted)
            if wanted[self.log_std]:
                out[self.log_std] = hv_s
            chunks.append(self._join(out, r_delta))
        product = th.cat(chunks).to(vectors.dtype)
        return product if outputs is None else product.mul_(outputs)

    def fisher(
        self, flat: th.Tensor, obs: th.Tensor, weight: th.Tensor, dtype: th.dtype | None = None
    ) -> FisherProduct:
        """v -> F v at ``flat``, with products in ``dtype`` (default the parameters'). F is the Fisher
        sum_t weight_t J_t^T diag(sigma^-2) J_t on the network (J_t = d mu_t / d theta) and
        2 sum_t weight_t on the log-stds, which is the Hessian of sum_t weight_t KL(pi_flat || pi_theta)(s_t)
        at theta = flat."""
        kept = []
        obs = obs.reshape(obs.shape[0], obs.shape[1], -1).to(flat.dtype)
        for tasks in self._chunks(flat.shape[0], obs.shape[1]):
            params = self._split(flat[tasks])
            _, inputs, slopes, _ = self._forward(params, obs[tasks], hessian=False)
            inv_var = th.exp(-2 * self._log_std(params))
            kept.append(Linearization(tasks, params, inputs, slopes, inv_var, weight[tasks]).to(dtype))
        return FisherProduct(self, kept)

    def fisher_vp(self, linearizations: list[Linearization], vectors: th.Tensor) -> th.Tensor:
        """Per-task Fisher (see ``fisher``) times vectors [M, P], as ``hvp`` for dtypes."""
        chunks = []
        for lin in linearizations:
            direction = self._split(vectors[lin.tasks].to(lin.inv_var.dtype))
            weight = lin.weight
            assert weight is not None  # a Fisher linearization (fisher)
            r_mu, _ = self._r_forward(lin, direction, keep=False, live=[True] * len(self.sizes))
            out: list[th.Tensor | None] = [None] * len(self.sizes)
            self._backward(lin, r_mu.mul_(weight.unsqueeze(-1) * lin.inv_var), out)
            out[self.log_std] = 2 * weight.sum(1, keepdim=True) * direction[self.log_std]
            chunks.append(self._join(out, r_mu))
        return th.cat(chunks).to(vectors.dtype)


@dataclass
class HessianProduct:
    """v -> H v of one inner loss at its kept linearizations (``MLPDerivatives.hvp`` as a callable)."""

    derivatives: MLPDerivatives
    linearizations: list[Linearization]

    def __call__(self, vectors: th.Tensor, outputs: th.Tensor | None = None) -> th.Tensor:
        return self.derivatives.hvp(self.linearizations, vectors, outputs)

    def to(self, dtype: th.dtype | None) -> HessianProduct:
        return HessianProduct(self.derivatives, [lin.to(dtype) for lin in self.linearizations])


@dataclass
class FisherProduct:
    """v -> F v at kept linearizations (``MLPDerivatives.fisher_vp`` as a callable)."""

    derivatives: MLPDerivatives
    linearizations: list[Linearization]

    def __call__(self, vectors: th.Tensor) -> th.Tensor:
        return self.derivatives.fisher_vp(self.linearizations, vectors)
