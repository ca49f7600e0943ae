"""MAML-TRPO: model-agnostic meta-learning with a policy-gradient inner loop and a TRPO outer loop."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_maml.common.batch import Batch
from sb3_maml.common.env_util import VecEnvClass
from sb3_maml.common.hyperparameters import Rule, check_hyperparameters, count, in_range
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.iteration_seeds import IterationSeeds
from sb3_maml.common.meta_algorithm import PAPER_META_ITERATIONS, MetaAlgorithm
from sb3_maml.common.policies import MAMLPolicy
from sb3_maml.maml.curvature_dtype import (
    AUTO,
    as_dtype,
    auto_choice_line,
    curvature_dtype_name,
    resolve_curvature_dtype,
)
from sb3_maml.maml.objective import MetaObjective
from sb3_maml.maml.trpo import trpo_step

__all__ = ["MAML", "PAPER_META_ITERATIONS"]


# MAML's own arguments: the TRPO step's and the curvature's subsample.
TRPO_RULES: dict[str, Rule] = {
    "max_kl": in_range(lambda v: 0 < v < np.inf),
    "cg_iters": count(1),
    "cg_damping": in_range(lambda v: 0 <= v < np.inf),
    "ls_max_steps": count(1),
    "ls_backtrack_ratio": in_range(lambda v: 0 < v < 1),
    "cg_subsample": in_range(lambda v: 0 < v <= 1),
}


class MAML(MetaAlgorithm):
    """
    Model-Agnostic Meta-Learning for reinforcement learning, second order, with a policy-gradient inner
    loop and a TRPO outer loop.

    Paper: Finn, Abbeel, Levine (2017), "Model-Agnostic Meta-Learning for Fast Adaptation of Deep
    Networks", https://arxiv.org/abs/1703.03400; the default inner loss is the low variance curvature
    (LVC) objective of Rothfuss et al. (2019), "ProMP: Proximal Meta-Policy Search",
    https://arxiv.org/abs/1810.06784. Reference code: pytorch-maml-rl (Deleu), ProMP.

    Each meta-iteration samples ``meta_batch_size`` tasks, adapts to each with ``num_inner_steps``
    policy-gradient steps on ``fast_batch_size`` episodes, samples validation episodes with the adapted
    policies and takes a TRPO step on their mean surrogate loss, differentiated through the adaptation.
    Seeded runs are bit-identical and, under ``torchrun``, the same at any world size; truncation,
    seeding and data parallelism are described on the docs page (docs/modules/maml.md).

    :param policy: the policy model to use (``"MlpPolicy"`` or a ``MAMLPolicy`` subclass)
    :param env: an env id, env or VecEnv offering ``sample_tasks(n)`` and ``reset_task(task)`` (or
        ``set_task``) on the env or one of its wrappers, with Box spaces. An id becomes
        ``meta_batch_size * fast_batch_size`` slots of the env's own batched VecEnv if its class declares
        one (``sb3_vec_env_cls``, as ``CarmlNavEnv`` does; see ``sb3_maml.common.env_util``), otherwise
        ``fast_batch_size`` envs in ``vec_env_cls``
    :param fast_lr: inner-loop step size alpha; a float or a schedule of the remaining progress
    :param learn_fast_lr: Meta-SGD (Li et al. 2017, https://arxiv.org/abs/1707.09835): one inner step size
        per actor parameter, starting at ``fast_lr`` (a float then) and meta-learned with the parameters:
        after each accepted TRPO step, one Adam step on their logarithms (so they stay positive) along the
        exact derivative of the same surrogate. Kept in the policy (``policy.log_fast_lr``), so zips carry
        them, and a loaded zip's ``fast_lr`` is only where they started
    :param fast_lr_learning_rate: Adam's step size on the log step sizes (``learn_fast_lr``): a bound of
        about this fraction on each step size's change per meta-iteration, small enough to leave the
        TRPO step's trust region about as it is
    :param num_inner_steps: number of inner policy-gradient steps (each on freshly sampled episodes);
        0 trains the meta-policy itself with TRPO on the task distribution, the MAML paper's
        "pretrained" baseline (evaluate it with ``adapt(task, num_steps=1)``: the same inner step)
    :param meta_batch_size: number of tasks per meta-iteration
    :param fast_batch_size: number of episodes per task and per step (inner and validation)
    :param gamma: discount factor
    :param gae_lambda: GAE lambda (1.0: Monte-Carlo returns minus the baseline, as in MAML)
    :param max_kl: TRPO trust-region size, the bound on the mean KL(pi_old || pi_new)
    :param cg_iters: conjugate-gradient iterations for the natural-gradient direction
    :param cg_damping: damping added to the KL Hessian
    :param ls_max_steps: maximum number of backtracking line-search steps
    :param ls_backtrack_ratio: step-size shrink factor of the line search
    :param first_order: drop the second-order terms of the meta-gradient (first-order MAML)
    :param inner_loss: ``"lvc"`` (ProMP's low variance curvature objective) or ``"reinforce"``
        (the log-likelihood objective of the MAML paper)
    :param normalize_advantages: normalize the advantages per task
    :param baseline: ``"linear"`` (rllab's linear feature baseline fitted per task, as in MAML) or
        ``"value_net"``: the policy's value head (``net_arch=dict(vf=[...])``) shared by all tasks, fitted
        on every iteration's TD(lambda) returns and bootstrapping truncated episodes (``value_baseline.py``)
    :param valid_baseline: the baseline of the validation episodes, whose advantages the outer step
        uses; None (default): ``baseline``. ``baseline="linear", valid_baseline="value_net"`` keeps the
        inner step (and so test-time adaptation) on MAML's per-task linear fit, while the outer step
        gets a critic fitted on adapted policies' episodes only: one critic fitted on both phases would
        average the meta-policy's values with the adapted policies', which differ most where MAML works
    :param vf_learning_rate: Adam step size of the value net (``"value_net"`` in either baseline)
    :param vf_epochs: passes over an iteration's steps per value-net fit
    :param vf_batch_size: steps per value-net minibatch
    :param policy_kwargs: additional arguments passed to the policy on creation
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: verbosity level: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param cg_subsample: fraction of each task's episodes (drawn with the seeded torch RNG) on which
        the curvature of the conjugate gradient, the KL-Hessian-vector products, is computed, as TRPO
        implementations do for the Fisher; 1.0 (default) is exact. The gradient, the surrogate and the
        line search's KL always use all episodes, so an accepted step still has KL <= max_kl; smaller
        values make the outer step about proportionally cheaper and the search direction noisier
    :param curvature_dtype: dtype in which the KL-Hessian-vector products run: ``"auto"`` (default)
        bfloat16 where the device multiplies it natively and the closed-form derivatives are used, else
        the policy's dtype (``sb3_maml.maml.curvature_dtype``; resolved at setup, again on load, into
        ``resolved_curvature_dtype``, while a zip keeps ``"auto"``); a floating dtype (name or
        ``torch.dtype``, e.g. ``"bfloat16"``), which needs the closed-form derivatives (an MLP of Linear
        and ReLU / Tanh / Identity layers, as ``MlpPolicy``); None: the policy's dtype. Only the conjugate
        gradient's direction is affected: the gradient, the surrogate and the line search's KL stay in
        the policy's dtype, so an accepted step still has KL <= max_kl
    :param torch_threads: torch intra-op threads used by ``learn``, ``adapt`` and ``evaluate_adaptation``
        (``th.set_num_threads``; the previous setting is restored when they return or raise); None
        leaves torch's setting alone (the default, 1, is measured in docs/misc/benchmarks.md)
    :param env_kwargs: keyword arguments of ``gym.make`` for an env id
    :param vec_env_cls: the VecEnv class for an env id (SB3's ``vec_env_cls``, e.g. ``SubprocVecEnv``);
        None: the env's declared batched VecEnv, else ``DummyVecEnv``
    :param adapted_params: what the inner loop adapts: ``"all"`` actor parameters (MAML, the default),
        ``"head"`` (ANIL, Raghu et al. 2020: the last linear layer of the action mean and the log-stds) or
        ``"context"`` (CAVIA, Zintgraf et al. 2019: a context vector of ``context_size`` entries joined to
        the policy's input, 0 for every task before its inner step; the outer step moves the network
        only). The outer step differentiates through that step as through MAML's; Meta-SGD's step sizes
        apply to the adapted parameters
    :param context_size: the context's size with ``adapted_params="context"`` (else 0)
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    _hyperparameter_rules: ClassVar[dict[str, Rule]] = {**MetaAlgorithm._hyperparameter_rules, **TRPO_RULES}

    def __init__(
        self,
        policy: str | type[MAMLPolicy],
        env: GymEnv | str | None,
        fast_lr: float | Schedule = 0.1,
        learn_fast_lr: bool = False,
        fast_lr_learning_rate: float = 0.01,
        num_inner_steps: int = 1,
        meta_batch_size: int = 20,
        fast_batch_size: int = 20,
        gamma: float = 0.99,
        gae_lambda: float = 1.0,
        max_kl: float = 0.01,
        cg_iters: int = 10,
        cg_damping: float = 1e-5,
        ls_max_steps: int = 15,
        ls_backtrack_ratio: float = 0.8,
        first_order: bool = False,
        inner_loss: str = "lvc",
        normalize_advantages: bool = True,
        baseline: str = "linear",
        valid_baseline: str | None = None,
        vf_learning_rate: float = 1e-3,
        vf_epochs: int = 5,
        vf_batch_size: int = 4096,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        cg_subsample: float = 1.0,
        curvature_dtype: str | th.dtype | None = AUTO,
        torch_threads: int | None = 1,
        env_kwargs: dict[str, Any] | None = None,
        vec_env_cls: VecEnvClass | None = None,
        adapted_params: str = "all",
        context_size: int = 0,
        _init_setup_model: bool = True,
    ) -> None:
        trpo = {
            "max_kl": max_kl, "cg_iters": cg_iters, "cg_damping": cg_damping, "ls_max_steps": ls_max_steps,
            "ls_backtrack_ratio": ls_backtrack_ratio, "cg_subsample": cg_subsample,
        }  # fmt: skip
        check_hyperparameters(trpo, TRPO_RULES)
        self.max_kl, self.cg_damping, self.cg_subsample, self.ls_backtrack_ratio = map(
            float, (max_kl, cg_damping, cg_subsample, ls_backtrack_ratio)
        )
        self.cg_iters, self.ls_max_steps = cg_iters, ls_max_steps
        self.first_order = first_order
        self.curvature_dtype = curvature_dtype_name(curvature_dtype)
        super().__init__(
            policy,
            env,
            fast_lr=fast_lr,
            num_inner_steps=num_inner_steps,
            meta_batch_size=meta_batch_size,
            fast_batch_size=fast_batch_size,
            gamma=gamma,
            gae_lambda=gae_lambda,
            inner_loss=inner_loss,
            normalize_advantages=normalize_advantages,
            baseline=baseline,
            valid_baseline=valid_baseline,
            vf_learning_rate=vf_learning_rate,
            vf_epochs=vf_epochs,
            vf_batch_size=vf_batch_size,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
            torch_threads=torch_threads,
            env_kwargs=env_kwargs,
            vec_env_cls=vec_env_cls,
            learn_fast_lr=learn_fast_lr,
            fast_lr_learning_rate=fast_lr_learning_rate,
            adapted_params=adapted_params,
            context_size=context_size,
            _init_setup_model=_init_setup_model,
        )

    def _setup_model(self) -> None:
        self.curvature_dtype = curvature_dtype_name(self.curvature_dtype)
        super()._setup_model()
        if self.learn_fast_lr:  # Meta-SGD: the outer step moves the step sizes with theta (``train``)
            self.fast_lr_optimizer = th.optim.Adam([self.policy.log_fast_lr], lr=self.fast_lr_learning_rate)
        # Resolved here, not saved: a zip keeps the user's choice and a loading machine resolves its own.
        self.resolved_curvature_dtype = resolve_curvature_dtype(
            self.curvature_dtype, self.device, self.derivatives.closed_form
        )

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        """SB3's, then (``verbose=1``, rank 0) the dtype ``"auto"`` chose, once per ``learn``: where training
        starts, not at every load of a zip."""
        result = super()._setup_learn(*args, **kwargs)
        if self.curvature_dtype == AUTO and self.verbose >= 1 and self._ranks.is_main:
            policy_dtype = next(self.policy.parameters()).dtype
            print(auto_choice_line(self.resolved_curvature_dtype, self.device, policy_dtype))
        return result

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "resolved_curvature_dtype"]

    def train(self, objective: MetaObjective) -> None:
        """One TRPO step on ``objective``, the current meta-iteration's meta-objective."""
        theta = objective.theta_old
        loss_before = objective.loss_old
        gradient = self.meta_trained(objective.gradient())
        kl_hvp: Callable[[th.Tensor], th.Tensor] = objective.kl_hvp
        if self.adapted_params == "context":
            kl_hvp = self._network_block(objective.kl_hvp)
        result = trpo_step(
            theta,
            loss_before,
            gradient,
            kl_hvp,
            objective.loss_and_kl,
            max_kl=self.max_kl,
            cg_iters=self.cg_iters,
            cg_damping=self.cg_damping,
            ls_max_steps=self.ls_max_steps,
            ls_backtrack_ratio=self.ls_backtrack_ratio,
            release_curvature=objective.release_curvature,
        )
        if result.accepted:
            self.policy.set_flat_actor_params(result.params)
        elif result.nonfinite:
            warnings.warn(f"MAML: TRPO step rejected ({result.reason}); parameters restored", stacklevel=2)
        if self.fast_lr_optimizer is not None and result.accepted:  # theta and alpha move together
            self._step_fast_lr(objective.fast_lr_gradient())
        self._n_updates += 1
        self.logger.record("train/kl", result.kl)
        self.logger.record("train/surrogate_before", loss_before)
        self.logger.record("train/surrogate_after", result.loss_after if result.accepted else loss_before)
        self.logger.record("train/line_search_steps", result.line_search_steps)
        self.logger.record("train/step_accepted", int(result.accepted))
        self.logger.record("train/nonfinite", int(result.nonfinite))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if not result.accepted:
            self.logger.record("train/rejected_because", result.reason, exclude="tensorboard")

    def _network_block(self, product: Callable[[th.Tensor], th.Tensor]) -> Callable[[th.Tensor], th.Tensor]:
        """v -> P A P v + (I - P) v, for P the projection on the network's parameters (``meta_trained``): the
        conjugate gradient on a gradient without context entries then finds a step without them too."""

        def projected(v: th.Tensor) -> th.Tensor:
            network = self.meta_trained(v)
            return self.meta_trained(product(network)) + (v - network)

        return projected

    def _step_fast_lr(self, gradient: th.Tensor) -> None:
        """Meta-SGD's step: Adam on log alpha along d surrogate / d log alpha = alpha * d surrogate / d alpha
        (skipped, with a warning, if that is not finite)."""
        log_fast_lr = self.policy.log_fast_lr
        if self._adapted is not None:  # a step size that multiplies no adapted parameter has no gradient
            gradient = gradient * self._adapted
        grad = (gradient * log_fast_lr.detach().exp()).to(log_fast_lr.dtype)
        if not bool(th.isfinite(grad).all()):
            warnings.warn("MAML: non-finite step-size gradient; step sizes left unchanged", stacklevel=3)
            return
        log_fast_lr.grad = grad
        assert self.fast_lr_optimizer is not None  # train steps alpha with learn_fast_lr only
        self.fast_lr_optimizer.step()
        log_fast_lr.grad = None
        alpha = log_fast_lr.detach().exp()
        if self._adapted is not None:
            alpha = alpha[self._adapted.bool()]
        self.logger.record("train/fast_lr_mean", float(alpha.mean()))
        self.logger.record("train/fast_lr_min", float(alpha.min()))
        self.logger.record("train/fast_lr_max", float(alpha.max()))

    def _outer_step(
        self,
        inner_loop: InnerLoop,
        theta: th.Tensor,
        steps: list[InnerStep],
        valid_batch: Batch,
        seeds: IterationSeeds,
        block: slice,
    ) -> None:
        """TRPO on the meta-objective of the iteration's batches (``MetaObjective``)."""
        curvature_keys = None
        if self.cg_subsample < 1:
            tasks_range = range(block.start, block.stop)
            curvature_keys = [
                seeds.curvature_keys(k, tasks_range, self.fast_batch_size)
                for k in range(self.num_inner_steps + 1)
            ]
        objective = MetaObjective(
            inner_loop,
            theta,
            steps,
            valid_batch,
            self.first_order,
            self.cg_subsample,
            as_dtype(self.resolved_curvature_dtype),
            self._ranks,
            curvature_keys,
        )
        self.train(objective)
        del objective  # its curvature is the iteration's largest memory: freed before the value fit
