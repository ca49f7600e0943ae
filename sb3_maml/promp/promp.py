"""ProMP: Proximal Meta-Policy Search, MAML's meta-objective optimised without the conjugate gradient."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import FloatSchedule

from sb3_maml.common.batch import Batch
from sb3_maml.common.env_util import VecEnvClass
from sb3_maml.common.hyperparameters import (
    SHARED_RULES,
    Rule,
    check_hyperparameters,
    count,
    flag,
    in_range,
    positive,
)
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.iteration_seeds import IterationSeeds
from sb3_maml.common.meta_algorithm import MetaAlgorithm
from sb3_maml.common.policies import MAMLPolicy
from sb3_maml.promp.objective import ProMPEvaluation, ProMPObjective

# ProMP's own arguments, by their constructor names (the model keeps learning_rate as outer_learning_rate).
PROMP_RULES: dict[str, Rule] = {
    "learning_rate": positive(schedule=True),
    "n_epochs": count(1),
    "clip_range": in_range(lambda v: 0 < v < 1, schedule=True),
    "init_inner_kl_penalty": in_range(lambda v: 0 <= v < np.inf),
    "adaptive_inner_kl_penalty": flag,
    "target_inner_kl": in_range(lambda v: 0 < v < np.inf),
}


class ProMP(MetaAlgorithm):
    """
    Proximal Meta-Policy Search: the same second-order meta-objective as MAML (an LVC policy-gradient inner
    step, differentiated through), optimised by a few epochs of Adam on PPO's clipped surrogate of the
    adapted policies plus a KL penalty that keeps each pre-adaptation policy near the one that sampled,
    instead of TRPO's conjugate gradient and line search.

    Paper: Rothfuss, Lee, Clavera, Asfour, Abbeel (2019), "ProMP: Proximal Meta-Policy Search",
    https://arxiv.org/abs/1810.06784. Reference code: ProMP (TensorFlow 1), whose run script's settings
    are the defaults here.

    Each meta-iteration samples ``meta_batch_size`` tasks, ``fast_batch_size`` episodes per task, takes
    ``num_inner_steps`` inner steps, samples validation episodes with the adapted policies, then runs
    ``n_epochs`` Adam steps on ``sb3_maml.promp.objective.ProMPObjective`` on those batches (the adaptation
    redone from the current parameters at every epoch). Sampling, the inner loop and its derivatives, the
    baselines, the data-parallel reductions, save/load with exact resume, callbacks, ``adapt`` and the
    evaluation are MAML's (``sb3_maml.common.meta_algorithm.MetaAlgorithm``).

    :param policy: the policy model to use (``"MlpPolicy"`` or a ``MAMLPolicy`` subclass)
    :param env: an env id, env or VecEnv with the task API (as ``MAML``'s)
    :param fast_lr: inner-loop step size alpha; a float or a schedule of the remaining progress (ProMP's
        ``inner_lr``)
    :param learning_rate: Adam's step size on the meta-parameters; a float or a schedule of the remaining
        progress (as SB3's PPO takes it)
    :param n_epochs: Adam steps on each meta-iteration's batches (ProMP's ``num_promp_steps``)
    :param clip_range: the clipping range epsilon of the outer surrogate (``clip_eps``); a float or a
        schedule
    :param init_inner_kl_penalty: the KL penalty's starting coefficient eta, one per inner step
    :param adaptive_inner_kl_penalty: after each meta-iteration, halve an inner step's eta if its KL was
        below ``target_inner_kl / 1.5`` and double it if above ``1.5 * target_inner_kl``
    :param target_inner_kl: the inner steps' target KL (only with ``adaptive_inner_kl_penalty``)
    :param num_inner_steps: number of inner policy-gradient steps
    :param meta_batch_size: number of tasks per meta-iteration
    :param fast_batch_size: number of episodes per task and per step (inner and validation)
    :param gamma: discount factor
    :param gae_lambda: GAE lambda
    :param inner_loss: ``"lvc"`` (ProMP's low variance curvature objective) or ``"reinforce"``
    :param normalize_advantages: normalize the advantages per task
    :param baseline: ``"linear"`` or ``"value_net"`` (as ``MAML``'s)
    :param valid_baseline: the validation episodes' baseline (None: ``baseline``)
    :param vf_learning_rate: Adam step size of the value net (``"value_net"`` in either baseline)
    :param vf_epochs: passes over an iteration's steps per value-net fit
    :param vf_batch_size: steps per value-net minibatch
    :param policy_kwargs: additional arguments passed to the policy on creation
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: verbosity level: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param torch_threads: torch intra-op threads used by ``learn``, ``adapt`` and the evaluation
    :param env_kwargs: keyword arguments of ``gym.make`` for an env id
    :param vec_env_cls: the VecEnv class for an env id
    :param adapted_params: what the inner loop adapts: ``"all"`` actor parameters (MAML, the default),
        ``"head"`` (ANIL, Raghu et al. 2020: the last linear layer of the action mean and the log-stds) or
        ``"context"`` (CAVIA, Zintgraf et al. 2019: a context vector of ``context_size`` entries joined to
        the policy's input, 0 for every task before its inner step; the outer step moves the network
        only). The outer step differentiates through that step as through MAML's
    :param context_size: the context's size with ``adapted_params="context"`` (else 0)
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    _hyperparameter_rules: ClassVar[dict[str, Rule]] = {
        **MetaAlgorithm._hyperparameter_rules,
        **{
            ("outer_learning_rate" if name == "learning_rate" else name): rule
            for name, rule in PROMP_RULES.items()
        },
    }

    def __init__(
        self,
        policy: str | type[MAMLPolicy],
        env: GymEnv | str | None,
        fast_lr: float | Schedule = 0.1,
        learning_rate: float | Schedule = 1e-3,
        n_epochs: int = 5,
        clip_range: float | Schedule = 0.3,
        init_inner_kl_penalty: float = 5e-4,
        adaptive_inner_kl_penalty: bool = False,
        target_inner_kl: float = 0.01,
        num_inner_steps: int = 1,
        meta_batch_size: int = 40,
        fast_batch_size: int = 20,
        gamma: float = 0.99,
        gae_lambda: float = 1.0,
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
        torch_threads: int | None = 1,
        env_kwargs: dict[str, Any] | None = None,
        vec_env_cls: VecEnvClass | None = None,
        adapted_params: str = "all",
        context_size: int = 0,
        _init_setup_model: bool = True,
    ) -> None:
        promp = {
            "learning_rate": learning_rate, "n_epochs": n_epochs, "clip_range": clip_range,
            "init_inner_kl_penalty": init_inner_kl_penalty, "target_inner_kl": target_inner_kl,
            "adaptive_inner_kl_penalty": adaptive_inner_kl_penalty, "num_inner_steps": num_inner_steps,
        }  # fmt: skip
        check_hyperparameters(promp, {**SHARED_RULES, **PROMP_RULES})  # the coefficients' count first
        # SB3's learning_rate schedule drives fast_lr here (as in MAML); Adam's step size is its own.
        self.outer_learning_rate = learning_rate if callable(learning_rate) else float(learning_rate)
        self.n_epochs, self.adaptive_inner_kl_penalty = n_epochs, bool(adaptive_inner_kl_penalty)
        self.clip_range = clip_range if callable(clip_range) else float(clip_range)
        self.target_inner_kl = float(target_inner_kl)
        self.init_inner_kl_penalty = float(init_inner_kl_penalty)
        self.inner_kl_coef = [self.init_inner_kl_penalty] * num_inner_steps
        self.meta_optimizer: th.optim.Adam | None = None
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
            adapted_params=adapted_params,
            context_size=context_size,
            _init_setup_model=_init_setup_model,
        )

    def _setup_model(self) -> None:
        super()._setup_model()
        if len(self.inner_kl_coef) != self.num_inner_steps:  # num_inner_steps changed at load
            self.inner_kl_coef = [self.init_inner_kl_penalty] * self.num_inner_steps
        self.meta_optimizer = th.optim.Adam(self._actor_parameters(), lr=self._current("outer_learning_rate"))

    def _current(self, name: str) -> float:
        """The current value of ``learning_rate`` or ``clip_range`` (a float, or its schedule's value)."""
        return float(FloatSchedule(getattr(self, name))(self._current_progress_remaining))

    def _actor_parameters(self) -> list[th.nn.Parameter]:
        named = dict(self.policy.named_parameters())
        return [named[name] for name in self.policy.actor_names]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "meta_optimizer"], variables  # Adam's moments: a resumed run goes on exactly

    def set_parameters(
        self,
        load_path_or_dict: str | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """MAML's ``set_parameters``; Adam's step size stays this model's ``learning_rate``."""
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        if self.meta_optimizer is not None:
            for group in self.meta_optimizer.param_groups:
                group["lr"] = self._current("outer_learning_rate")

    def _outer_step(
        self,
        inner_loop: InnerLoop,
        theta: th.Tensor,
        steps: list[InnerStep],
        valid_batch: Batch,
        seeds: IterationSeeds,
        block: slice,
    ) -> None:
        """``n_epochs`` Adam steps on ProMP's objective of the iteration's batches, then the penalty's
        coefficients adapted to the inner steps' KL."""
        del seeds, block  # every epoch uses all of this rank's episodes
        clip_range = self._current("clip_range")
        objective = ProMPObjective(
            inner_loop, self.policy, theta, steps, valid_batch, clip_range, self.inner_kl_coef, self._ranks
        )
        assert self.meta_optimizer is not None  # made by _setup_model
        for group in self.meta_optimizer.param_groups:
            group["lr"] = self._current("outer_learning_rate")
        parameters = self._actor_parameters()
        first: ProMPEvaluation | None = None
        nonfinite = False
        for _ in range(self.n_epochs):
            evaluation = objective.evaluate(self.policy.get_flat_actor_params())
            first = evaluation if first is None else first
            assert evaluation.gradient is not None  # asked for
            gradient = self.meta_trained(evaluation.gradient)
            if not bool(th.isfinite(gradient).all()):
                nonfinite = True
                break
            views = self.policy.unflatten(gradient.to(parameters[0].dtype))
            for name, parameter in zip(self.policy.actor_names, parameters, strict=True):
                parameter.grad = views[name].detach().clone()
            self.meta_optimizer.step()
            self.meta_optimizer.zero_grad(set_to_none=True)
        assert first is not None  # n_epochs >= 1
        after = objective.evaluate(self.policy.get_flat_actor_params(), need_gradient=False)
        nonfinite = nonfinite or not th.isfinite(th.tensor([after.loss, *after.inner_kls])).all()
        if nonfinite:
            self.policy.set_flat_actor_params(theta)
            warnings.warn("ProMP: non-finite objective or gradient; parameters restored", stacklevel=2)
            after = first
        elif self.adaptive_inner_kl_penalty:
            self.inner_kl_coef = [
                coef / 2
                if kl < self.target_inner_kl / 1.5
                else coef * 2
                if kl > 1.5 * self.target_inner_kl
                else coef
                for coef, kl in zip(self.inner_kl_coef, after.inner_kls, strict=True)
            ]
        self._n_updates += 1
        self.logger.record("train/loss_before", first.loss)
        self.logger.record("train/loss_after", after.loss)
        self.logger.record("train/surrogate_before", first.surrogate)
        self.logger.record("train/surrogate_after", after.surrogate)
        self.logger.record("train/clip_fraction", after.clip_fraction)
        if after.inner_kls:
            self.logger.record("train/inner_kl", sum(after.inner_kls) / len(after.inner_kls))
            self.logger.record("train/inner_kl_coef", sum(self.inner_kl_coef) / len(self.inner_kl_coef))
        self.logger.record("train/nonfinite", int(nonfinite))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
