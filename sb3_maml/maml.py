"""MAML-TRPO: model-agnostic meta-learning with a policy-gradient inner loop and a TRPO outer loop."""

from __future__ import annotations

import contextlib
import glob
import io
import numbers
import os
import random
import sys
import tempfile
import time
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.adaptation import AdaptedPolicy, adaptation_path
from sb3_maml.checkpoint import check_checkpoint, read_checkpoint_data
from sb3_maml.derivatives import derivatives_for
from sb3_maml.distributed import Ranks, from_environment
from sb3_maml.episode_seeds import IterationSeeds
from sb3_maml.inner_loop import InnerLoop
from sb3_maml.malloc import release_freed_memory
from sb3_maml.meta_objective import MetaObjective, kept_tasks
from sb3_maml.objectives import INNER_LOSSES
from sb3_maml.policies import MAMLPolicy
from sb3_maml.returns import Batch, process_episodes
from sb3_maml.sampler import Episodes, TaskSampler, episode_step_limit
from sb3_maml.trpo import trpo_step
from sb3_maml.value_baseline import ValueBaseline
from sb3_maml.vec_envs import VecEnvClass, make_meta_vec_env

SelfMAML = TypeVar("SelfMAML", bound="MAML")

_SET_TASK_NAMES = ("reset_task", "set_task")
BASELINES = ("linear", "value_net")
PAPER_META_ITERATIONS = 200  # what learn() runs with no budget: the paper's 200 meta-iterations


def _vec_has(env: VecEnv, name: str) -> bool:
    """Whether a VecEnv's sub-envs (or the VecEnv itself, for batched envs) offer ``name``."""
    try:
        if env.has_attr(name):
            return True
    except Exception:  # some VecEnvs cannot look attributes up; fall back to the object itself
        pass
    return hasattr(env.unwrapped, name)


def _wrapped_has(env: gym.Env, name: str) -> bool:
    """Whether ``env`` or any wrapper down to the unwrapped env offers ``name`` (gymnasium's
    ``get_wrapper_attr`` lookup, which is also how a ``DummyVecEnv`` finds it)."""
    while True:
        if hasattr(env, name):  # a gymnasium Wrapper forwards no attributes: each level is asked
            return True
        if not isinstance(env, gym.Wrapper):
            return False
        env = env.env


def check_meta_env(env: gym.Env | VecEnv) -> None:
    """Raise TypeError/ValueError unless ``env`` has Box observation and action spaces and the task API."""
    if not isinstance(env, (gym.Env, VecEnv)):
        raise TypeError(f"env must be an env id, a gymnasium Env or an SB3 VecEnv, got {type(env).__name__}")
    if not isinstance(env.observation_space, spaces.Box):
        raise TypeError(f"MAML needs a Box observation space, got {env.observation_space}")
    if not isinstance(env.action_space, spaces.Box):
        raise TypeError(f"MAML needs a continuous (Box) action space, got {env.action_space}")
    if isinstance(env, VecEnv):
        has = lambda name: _vec_has(env, name)  # noqa: E731
    else:
        has = lambda name: _wrapped_has(env, name)  # noqa: E731
    missing = [] if has("sample_tasks") else ["sample_tasks(n)"]
    if not any(has(name) for name in _SET_TASK_NAMES):
        missing.append("reset_task(task) (or set_task(task))")
    if missing:
        raise ValueError(
            f"MAML needs an env whose unwrapped env offers the task API; missing: {', '.join(missing)}"
        )


class MAML(BaseAlgorithm):
    """
    Model-Agnostic Meta-Learning for reinforcement learning, second order, with a policy-gradient inner
    loop and a TRPO outer loop.

    Paper: Finn, Abbeel, Levine (2017), "Model-Agnostic Meta-Learning for Fast Adaptation of Deep
    Networks", https://arxiv.org/abs/1703.03400; the default inner loss is the low variance curvature
    (LVC) objective of Rothfuss et al. (2019), "ProMP: Proximal Meta-Policy Search",
    https://arxiv.org/abs/1810.06784. Reference code: pytorch-maml-rl (Deleu), ProMP.

    Each meta-iteration samples ``meta_batch_size`` tasks from the env (``sample_tasks``), collects
    ``fast_batch_size`` episodes per task, adapts per task with ``num_inner_steps`` policy-gradient
    steps (linear feature baseline, GAE), collects validation episodes with the adapted policies and
    takes a TRPO step on the mean surrogate loss of the adapted policies, differentiated through the
    adaptation.

    With the linear baseline, truncated episodes (time limit) are not bootstrapped: the value after an
    episode's last step is 0 whether it terminated or was truncated, as in MAML and pytorch-maml-rl
    (the baseline has the time step among its features, so it learns the horizon's effect instead);
    ``baseline="value_net"`` bootstraps them from the observation they were cut at.

    A seeded model is reproducible from its construction: the env's seeds apply at its next reset
    (SB3's ``VecEnv.seed``), so ``learn`` resets it as SB3 does, and ``sample_tasks``, ``adapt`` and
    ``evaluate_adaptation`` reset it once first if no reset has happened since seeding. Training's
    draws (tasks, env seeds, action noise, curvature subsets) are keyed by (seed, meta-iteration, phase,
    task, episode) (``sb3_maml.episode_seeds``), so they do not depend on how the work is laid out.

    Started by ``torchrun`` (or in a script that made a default process group), training is
    data-parallel (``sb3_maml.distributed``): each rank samples and adapts a block of the meta-batch's
    tasks, the TRPO step's sums are all-reduced so every rank takes the same step, ``num_timesteps``
    counts all ranks' transitions, and rank 0 alone logs, saves and runs the callbacks.

    :param policy: the policy model to use (``"MlpPolicy"`` or a ``MAMLPolicy`` subclass)
    :param env: an env id, env or VecEnv offering ``sample_tasks(n)`` and ``reset_task(task)`` (or
        ``set_task``) on the env or one of its wrappers, with Box spaces. An id becomes
        ``meta_batch_size * fast_batch_size`` slots of the env's own batched VecEnv if its class declares
        one (``sb3_vec_env_cls``, as ``CarmlNavEnv`` does; see ``sb3_maml.vec_envs``), otherwise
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
    :param curvature_dtype: floating dtype (name or ``torch.dtype``) in which the KL-Hessian-vector
        products run, e.g. ``"bfloat16"``, which CPUs with AMX multiply several times faster; None
        (default) is the policy's dtype. Only the conjugate gradient's direction is affected: the
        gradient, the surrogate and the line search's KL stay in the policy's dtype, so an accepted step
        still has KL <= max_kl. Needs the closed-form derivatives (an MLP of Linear and ReLU / Tanh /
        Identity layers, as ``MlpPolicy``)
    :param torch_threads: torch intra-op threads used by ``learn``, ``adapt`` and ``evaluate_adaptation``
        (``th.set_num_threads``; the previous setting is restored when they return or raise); 1 by
        default because one thread
        was fastest on a 2-core machine (extra threads fight numpy and each other); None leaves torch's
        setting alone
    :param env_kwargs: keyword arguments of ``gym.make`` for an env id
    :param vec_env_cls: the VecEnv class for an env id (SB3's ``vec_env_cls``, e.g. ``SubprocVecEnv``);
        None: the env's declared batched VecEnv, else ``DummyVecEnv``
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MAMLPolicy}
    policy: MAMLPolicy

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
        curvature_dtype: str | th.dtype | None = None,
        torch_threads: int | None = 1,
        env_kwargs: dict[str, Any] | None = None,
        vec_env_cls: VecEnvClass | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        _check_hyperparameters(locals())
        curvature_dtype = _dtype_name(curvature_dtype)
        # numpy reals (np.float32 from a YAML or a sweep) become floats: SB3's schedules want floats.
        fast_lr = fast_lr if callable(fast_lr) else float(fast_lr)
        gamma, gae_lambda, max_kl, cg_damping, cg_subsample, ls_backtrack_ratio, vf_learning_rate = map(
            float, (gamma, gae_lambda, max_kl, cg_damping, cg_subsample, ls_backtrack_ratio, vf_learning_rate)
        )
        if env_kwargs is not None and not isinstance(env_kwargs, dict):
            raise TypeError(f"env_kwargs must be a dict, got {type(env_kwargs).__name__}")
        if (env_kwargs is not None or vec_env_cls is not None) and not isinstance(env, str):
            raise ValueError(
                "env_kwargs and vec_env_cls apply to an env id only; pass the env built with them"
            )
        # Under torchrun this joins (or creates) the process group: this rank samples a block of tasks.
        self._ranks: Ranks = from_environment(get_device(device))
        if self._ranks.device.type == "cuda":
            device = self._ranks.device  # NCCL: this rank's GPU
        if isinstance(env, str):
            n_local = len(range(meta_batch_size)[self._ranks.task_slice(meta_batch_size)])
            env = make_meta_vec_env(env, n_local, fast_batch_size, env_kwargs, vec_env_cls)
        if env is not None:
            check_meta_env(env)
        super().__init__(
            policy,
            env,
            learning_rate=fast_lr,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        self.fast_lr = fast_lr
        self.learn_fast_lr = learn_fast_lr
        self.fast_lr_learning_rate = float(fast_lr_learning_rate)
        self.fast_lr_optimizer: th.optim.Adam | None = None
        self.num_inner_steps = num_inner_steps
        self.meta_batch_size = meta_batch_size
        self.fast_batch_size = fast_batch_size
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.max_kl = max_kl
        self.cg_iters = cg_iters
        self.cg_damping = cg_damping
        self.cg_subsample = cg_subsample
        self.curvature_dtype = curvature_dtype
        self.torch_threads = torch_threads
        self.ls_max_steps = ls_max_steps
        self.ls_backtrack_ratio = ls_backtrack_ratio
        self.first_order = first_order
        self.inner_loss = inner_loss
        self.normalize_advantages = normalize_advantages
        self.baseline = baseline
        self.valid_baseline = valid_baseline
        self.vf_learning_rate = vf_learning_rate
        self.vf_epochs = vf_epochs
        self.vf_batch_size = vf_batch_size
        self.value_baseline: ValueBaseline | None = None
        self._nonfinite_episodes = 0
        self._rng_state: dict[str, Any] | None = None  # a loaded model's saved generators, for learn
        self._sampler: TaskSampler | None = None
        self._seed_reset_pending: VecEnv | None = None
        # The root of every training draw (episode_seeds): ``seed``, else drawn once (rank 0's).
        self._episode_seed: int | None = None
        self._warned_task_generator = False
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        # Again here: MAML.load(..., name=value) sets attributes without the constructor.
        _check_hyperparameters({name: getattr(self, name) for name in _HYPERPARAMETERS})
        self.curvature_dtype = _dtype_name(self.curvature_dtype)
        self.learning_rate = self.fast_lr  # the schedule follows fast_lr, also when load overrides it
        self._setup_lr_schedule()
        # Not set_random_seed: on load that would discard the generators the zip carries.
        self._seed(self.seed)
        self._ranks.task_slice(self.meta_batch_size)  # every rank needs a task
        if self._episode_seed is None:  # a loaded model keeps the one it saved
            seed = self.seed if self.seed is not None else np.random.SeedSequence().generate_state(1)[0]
            self._episode_seed = int(seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        if not isinstance(self.policy, MAMLPolicy):
            raise TypeError(f"MAML needs a MAMLPolicy (or subclass), got {type(self.policy).__name__}")
        self.policy = self.policy.to(self.device)
        # The derivative engine, chosen once: closed form for a plain MLP, autograd otherwise.
        self.derivatives = derivatives_for(self.policy)
        if self.curvature_dtype is not None and not self.derivatives.closed_form:
            raise ValueError(
                f"curvature_dtype={self.curvature_dtype!r} needs the closed-form derivatives: an actor "
                "MLP of Linear and ReLU / Tanh / Identity layers"
            )
        self.fast_lr_optimizer = None
        if self.learn_fast_lr:  # a Parameter, not a buffer: dtype and device moves keep Adam's reference
            n_params = self.policy.get_flat_actor_params().numel()
            log_fast_lr = th.full((n_params,), float(np.log(self.fast_lr)), device=self.device)
            self.policy.log_fast_lr = th.nn.Parameter(log_fast_lr, requires_grad=False)
            self.fast_lr_optimizer = th.optim.Adam([self.policy.log_fast_lr], lr=self.fast_lr_learning_rate)
        self.value_baseline = None
        if "value_net" in self._baselines():
            self.value_baseline = ValueBaseline(
                self.policy, self.vf_learning_rate, self.vf_epochs, self.vf_batch_size, self._ranks
            )
        self._sampler = None

    def set_parameters(
        self,
        load_path_or_dict: str | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """SB3's ``set_parameters``, across baselines and step-size settings: a zip saved with the other
        baseline loads (the value net's Adam moments start fresh, or are ignored), and so does one saved with
        the other ``learn_fast_lr`` (learned step sizes start at ``fast_lr``, or are dropped with a warning);
        the value net's and the step sizes' Adam step sizes are this model's (``vf_learning_rate``,
        ``fast_lr_learning_rate``: Adam's saved state would bring back the saved ones)."""
        if isinstance(load_path_or_dict, dict):
            params = dict(load_path_or_dict)
        else:  # a path: read here, so that it gets the same treatment as a dict
            _, params, _ = load_from_zip_file(load_path_or_dict, device=device)
        for name, owner in (
            ("value_baseline.optimizer", self.value_baseline),
            ("fast_lr_optimizer", self.fast_lr_optimizer),
        ):
            if owner is None:
                params.pop(name, None)
            elif name not in params:
                exact_match = False  # saved without it: a fresh optimizer
        policy_state = params.get("policy")
        if self.fast_lr_optimizer is None and policy_state is not None and "log_fast_lr" in policy_state:
            warnings.warn(
                "MAML: the zip's per-parameter step sizes (learn_fast_lr=True) are dropped: this model "
                "adapts with fast_lr; load with learn_fast_lr=True to keep them",
                stacklevel=2,
            )
            params["policy"] = {k: v for k, v in policy_state.items() if k != "log_fast_lr"}
        super().set_parameters(params, exact_match=exact_match, device=device)
        if self.value_baseline is not None:
            for group in self.value_baseline.optimizer.param_groups:
                group["lr"] = self.vf_learning_rate
        if self.fast_lr_optimizer is not None:
            for group in self.fast_lr_optimizer.param_groups:
                group["lr"] = self.fast_lr_learning_rate

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        if self.value_baseline is not None:  # Adam's moments: a resumed run fits on as it would have
            state_dicts = [*state_dicts, "value_baseline.optimizer"]
        if self.fast_lr_optimizer is not None:
            state_dicts = [*state_dicts, "fast_lr_optimizer"]
        return state_dicts, variables

    def save(
        self,
        path: str | Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """SB3's zip save, atomic for paths: written beside the target, then renamed over it, so an
        interrupted save (a full disk, a killed process) never destroys the previous checkpoint. In a
        data-parallel run only rank 0 writes (all ranks hold the same model); the others return."""
        if not self._ranks.is_main:
            return
        # The generators go into the zip's data, so that a run resumed from it continues exactly (a
        # loaded model that has not trained yet saves the ones it loaded, still to be restored).
        pending = self._rng_state
        self._rng_state = pending if pending is not None else self._capture_rng_state()
        try:
            self._save(path, exclude, include)
        finally:
            self._rng_state = pending

    def _save(
        self,
        path: str | Path | io.BufferedIOBase,
        exclude: Iterable[str] | None,
        include: Iterable[str] | None,
    ) -> None:
        if isinstance(path, io.BufferedIOBase):
            super().save(path, exclude, include)
            return
        target = Path(path)
        target = target if target.suffix else target.with_suffix(".zip")  # SB3's naming
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(target)
        fd, tmp = tempfile.mkstemp(
            dir=target.parent, prefix=f".{target.name}.{os.getpid()}.", suffix=_TMP_SUFFIX
        )
        try:
            with os.fdopen(fd, "wb") as f:
                super().save(f, exclude, include)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMAML], path: str | Path | io.BufferedIOBase, *args: Any, **kwargs: Any
    ) -> SelfMAML:
        """SB3's ``load``, with errors that name the file (``check_checkpoint``): a missing path is
        reported as given (SB3 says ``<path>.zip`` when the path already ends in .zip), a corrupt or
        truncated zip or one without SB3's data is a ValueError. A ``seed`` other than the zip's starts
        fresh generators from it (as rl_zoo3's ``-i`` with ``--seed`` expects); without one, or with the
        zip's own, learning resumes the saved generators exactly."""
        saved_seed = None
        if isinstance(path, (str, Path)):
            path = check_checkpoint(path)
            if kwargs.get("seed") is not None:
                saved_seed = read_checkpoint_data(path).get("seed")
        model = super().load(path, *args, **kwargs)
        seed = kwargs.get("seed")
        if seed is not None and seed != saved_seed:
            model.set_random_seed(seed)
        return model

    @classmethod
    def load_untrusted(
        cls: type[SelfMAML],
        path: str | Path,
        env: GymEnv,
        policy_kwargs: dict[str, Any] | None = None,
        device: th.device | str = "auto",
        **kwargs: Any,
    ) -> SelfMAML:
        """Load a zip from someone you do not trust without unpickling anything: an SB3 zip stores
        some fields as pickles, and unpickling runs whatever code the pickle names. Every pickled field
        is replaced (SB3's ``custom_objects``): the policy class by ``MAMLPolicy``, the spaces by
        ``env``'s, ``policy_kwargs`` by the given ones or a rebuild from the zip's readable text
        (Python literals and the activations of ``torch.nn``), the learning-rate schedule by the zip's
        plain ``fast_lr``, and the rest (last observations, episode buffers, saved generators) by None.
        Weights are read with ``torch.load(weights_only=True)``. A zip whose ``fast_lr`` is a schedule
        needs ``fast_lr=<float>`` among ``kwargs``.
        """
        fields = read_checkpoint_data(path)
        custom: dict[str, Any] = {}
        for key, value in fields.items():
            if isinstance(value, dict) and ":serialized:" in value:
                custom[key] = None
        vec_env = cls._wrap_env(env) if not isinstance(env, VecEnv) else env
        custom.update(
            policy_class=MAMLPolicy,
            observation_space=vec_env.observation_space,
            action_space=vec_env.action_space,
            policy_kwargs=_literal_policy_kwargs(fields.get("policy_kwargs"))
            if policy_kwargs is None
            else policy_kwargs,
        )
        for name in ("fast_lr", "learning_rate"):
            if name in custom and "fast_lr" not in kwargs:
                raise ValueError(
                    f"{path}: fast_lr is a schedule, which cannot be loaded without unpickling; pass fast_lr="
                )
        if "fast_lr" in kwargs:
            custom["learning_rate"] = kwargs["fast_lr"]
        custom.update(kwargs)
        return cls.load(path, env=vec_env, device=device, custom_objects=custom, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        excluded = ("_sampler", "_seed_reset_pending", "value_baseline", "derivatives", "_ranks")
        excluded += ("_warned_task_generator",)
        return [*super()._excluded_save_params(), *excluded]

    def _capture_rng_state(self) -> dict[str, Any]:
        """Python's, numpy's and torch's global generators and, where the env exposes them
        (``get_attr("np_random")``), its sub-envs' generators, which draw the tasks and starts."""
        state: dict[str, Any] = {"python": random.getstate(), "numpy": np.random.get_state()}
        state["torch"] = th.get_rng_state()
        if th.cuda.is_available() and th.cuda.is_initialized():  # the sampler's noise on a GPU policy
            state["cuda"] = th.cuda.get_rng_state_all()
        if self.env is not None:
            with contextlib.suppress(AttributeError, NotImplementedError):  # an env without generators
                state["env"] = self.env.get_attr("np_random")
        return state

    def _restore_rng_state(self) -> None:
        """Put back the generators saved with a loaded model, once, so that ``learn`` goes on exactly as the
        saved run would have; an env of another size keeps its own."""
        state, self._rng_state = self._rng_state, None
        if not state:
            return
        random.setstate(state["python"])
        np.random.set_state(state["numpy"])
        th.set_rng_state(state["torch"])
        if (
            state.get("cuda") is not None
            and th.cuda.is_available()
            and len(state["cuda"]) == th.cuda.device_count()
        ):
            th.cuda.set_rng_state_all(state["cuda"])
        generators = state.get("env")
        if generators is not None and self.env is not None and len(generators) == self.env.num_envs:
            for i, generator in enumerate(generators):
                self.env.set_attr("np_random", generator, indices=[i])

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed the RNGs and the env; the env's seeds take effect at its next reset (SB3's VecEnv). A
        seed given after loading wins over the generators the zip carried."""
        self._rng_state = None
        self._seed(seed)
        if seed is not None:
            self._episode_seed = int(seed)

    def _seed(self, seed: int | None) -> None:
        if self._rng_state is not None:  # a loaded model: learn puts back the generators it saved instead
            return
        super().set_random_seed(seed)
        if seed is not None and self.env is not None:
            self._seed_reset_pending = self.env

    def _apply_pending_seed(self) -> None:
        """Reset the env once if it was seeded and not reset since, so its sub-envs' generators are
        seeded before tasks are drawn or episodes sampled outside ``learn``."""
        env = getattr(self, "_seed_reset_pending", None)
        self._seed_reset_pending = None
        if env is not None and env is self.env:
            env.reset()

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        check_meta_env(env)
        super().set_env(env, force_reset)
        self._sampler = None

    # --- pieces of a meta-iteration --------------------------------------------------------------
    def _get_sampler(self) -> TaskSampler:
        if self.env is None:
            raise ValueError("this MAML model has no env: pass one to MAML.load(..., env=) or set_env()")
        self._apply_pending_seed()
        if self._sampler is None or self._sampler.env is not self.env:
            self._sampler = TaskSampler(self.env, self.policy)
        return self._sampler

    def sample_tasks(self, n: int) -> list[Any]:
        """``n`` training tasks from the env's task distribution (drawn by its first sub-env)."""
        return list(self._get_sampler().env.env_method("sample_tasks", n, indices=[0])[0])

    def _baselines(self) -> tuple[str, str]:
        """(inner, validation) baseline names."""
        return self.baseline, self.baseline if self.valid_baseline is None else self.valid_baseline

    def process_episodes(self, episodes: Episodes, valid: bool = False) -> Batch:
        """Baseline, GAE advantages and packing with this model's settings (``valid``: with the
        validation episodes' baseline). Episodes with a non-finite reward or observation are dropped
        first (counted in ``rollout/nonfinite_episodes``)."""
        self._nonfinite_episodes += episodes.drop_nonfinite()
        dtype = next(self.policy.parameters()).dtype
        return process_episodes(
            episodes,
            self.gamma,
            self.gae_lambda,
            self.normalize_advantages,
            dtype=dtype,
            device=self.device,
            value_fn=self.value_baseline if self._baselines()[valid] == "value_net" else None,
        )

    def _step_hook(self, callback: BaseCallback):
        def on_step(n_real: int, locals_: dict[str, Any]) -> bool:
            self.num_timesteps += n_real  # real transitions only (DESIGN: no filler steps)
            callback.update_locals(locals_)
            return callback.on_step()

        return on_step

    def inner_loop(self, fast_lr: float | None = None) -> InnerLoop:
        """The inner loop with this model's derivative engine and inner loss, at ``fast_lr`` (default: the
        learned per-parameter step sizes with ``learn_fast_lr``, else the schedule's current value): what
        training, ``adapt`` and evaluation all adapt with."""
        step_size: float | th.Tensor
        if fast_lr is not None:
            step_size = fast_lr
        elif self.learn_fast_lr:
            step_size = self.policy.log_fast_lr.detach().exp()
        else:
            step_size = float(self.lr_schedule(self._current_progress_remaining))
        return InnerLoop(self.derivatives, step_size, self.inner_loss)

    def train(self, objective: MetaObjective) -> None:
        """One TRPO step on ``objective``, the current meta-iteration's meta-objective."""
        theta = objective.theta_old
        loss_before = objective.loss_old
        gradient = objective.gradient()
        result = trpo_step(
            theta,
            loss_before,
            gradient,
            objective.kl_hvp,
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

    def _step_fast_lr(self, gradient: th.Tensor) -> None:
        """Meta-SGD's step: Adam on log alpha along d surrogate / d log alpha = alpha * d surrogate / d alpha
        (skipped, with a warning, if that is not finite)."""
        log_fast_lr = self.policy.log_fast_lr
        grad = (gradient * log_fast_lr.detach().exp()).to(log_fast_lr.dtype)
        if not bool(th.isfinite(grad).all()):
            warnings.warn("MAML: non-finite step-size gradient; step sizes left unchanged", stacklevel=3)
            return
        log_fast_lr.grad = grad
        self.fast_lr_optimizer.step()
        log_fast_lr.grad = None
        alpha = log_fast_lr.detach().exp()
        self.logger.record("train/fast_lr_mean", float(alpha.mean()))
        self.logger.record("train/fast_lr_min", float(alpha.min()))
        self.logger.record("train/fast_lr_max", float(alpha.max()))

    def _meta_iteration(self, callback: BaseCallback) -> bool:
        """Sample, adapt, sample again, TRPO; False if a callback stopped training. Data-parallel, this
        rank does its block of the tasks and the reductions make the step the whole meta-batch's."""
        sampler, on_step, ranks = self._get_sampler(), self._step_hook(callback), self._ranks
        self._nonfinite_episodes = 0
        callback.on_rollout_start()
        seeds = IterationSeeds(self._episode_seed, self._n_updates)
        block = ranks.task_slice(self.meta_batch_size)
        tasks = self._draw_tasks(seeds)[block]
        inner_loop = self.inner_loop()
        theta = self.policy.get_flat_actor_params()
        timings = {"sample": 0.0, "inner": 0.0, "outer": 0.0}
        first_episodes, steps = None, []
        params = theta
        for k in range(self.num_inner_steps):
            start = time.perf_counter()
            phase = seeds.phase(k, block.start, self.fast_batch_size)
            episodes = self._sample_phase(sampler, tasks, params, on_step, phase)
            if episodes is None:
                return False
            batch = self.process_episodes(episodes)
            first_episodes = episodes if first_episodes is None else first_episodes
            timings["sample"] += time.perf_counter() - start
            start = time.perf_counter()
            steps.append(inner_loop.step(params, batch, keep_curvature=not self.first_order))
            params = steps[-1].adapted
            timings["inner"] += time.perf_counter() - start
        start = time.perf_counter()
        phase = seeds.phase(self.num_inner_steps, block.start, self.fast_batch_size)
        valid_episodes = self._sample_phase(sampler, tasks, params, on_step, phase)
        if valid_episodes is None:
            return False
        valid_batch = self.process_episodes(valid_episodes, valid=True)
        timings["sample"] += time.perf_counter() - start
        callback.on_rollout_end()
        start = time.perf_counter()
        (n_kept,) = ranks.sums([kept_tasks([*(step.batch for step in steps), valid_batch]).sum()])
        if n_kept == 0:
            warnings.warn(
                "MAML: every task lost all its episodes to non-finite data; no step taken", stacklevel=2
            )
            self._n_updates += 1
            self.logger.record("train/step_accepted", 0)
            self._record_iteration(first_episodes or valid_episodes, valid_episodes, timings)
            return True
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
            _as_dtype(self.curvature_dtype),
            ranks,
            curvature_keys,
        )
        self.train(objective)
        del objective  # its curvature is the iteration's largest memory: freed before the value fit
        timings["outer"] += time.perf_counter() - start
        if self.value_baseline is not None:
            start = time.perf_counter()
            inner, valid = (name == "value_net" for name in self._baselines())
            batches = [step.batch for step in steps] if inner else []
            batches += [valid_batch] if valid else []
            fit = self.value_baseline.fit(batches, seeds.value_generator())
            self.logger.record("train/value_loss", fit)
            timings["value"] = time.perf_counter() - start
        # With no inner step the validation episodes are the meta-policy's own: before = after.
        before = valid_episodes if first_episodes is None else first_episodes
        self._record_iteration(before, valid_episodes, timings)
        return True

    def _draw_tasks(self, seeds: IterationSeeds) -> list[Any]:
        """The meta-batch's tasks, drawn by sub-env 0 from the iteration's task generator (where the
        env lets its generator be set) on rank 0, and sent to every rank."""
        tasks = None
        if self._ranks.is_main:
            env = self._get_sampler().env
            try:
                env.set_attr("np_random", seeds.task_generator(), indices=[0])
            except (AttributeError, NotImplementedError, TypeError) as error:
                if not self._warned_task_generator:
                    warnings.warn(
                        f"MAML: cannot set the env's np_random ({error}); tasks come from its own generator, "
                        "so they may depend on how many slots each rank has",
                        stacklevel=2,
                    )
                    self._warned_task_generator = True
            tasks = self.sample_tasks(self.meta_batch_size)
        return self._ranks.broadcast_object(tasks)

    def _sample_phase(
        self, sampler: TaskSampler, tasks: list[Any], params: th.Tensor, on_step: Any, seeds: Any
    ) -> Episodes | None:
        """One sampling phase on this rank's tasks; then ``num_timesteps`` counts every rank's
        transitions, and None (stop) on all ranks if rank 0's callbacks stopped training. A phase they
        stopped counts rank 0's transitions only, the ones its callbacks saw (the other ranks, which run
        no callbacks, learn of the stop when the phase ends)."""
        at_start, ranks = self.num_timesteps, self._ranks
        episodes = sampler.sample(tasks, params, self.fast_batch_size, on_step, seeds)
        local = self.num_timesteps - at_start
        n_total, n_stopped, n_main = ranks.sums([local, episodes is None, local if ranks.is_main else 0])
        self.num_timesteps = at_start + int(n_main if n_stopped else n_total)
        if n_stopped:
            return None
        if ranks.world_size > 1:
            # Every rank pads to the meta-batch's longest episode and packs to its largest task (after
            # dropping non-finite episodes, as one rank would): the shapes one rank would have, so each
            # task's arithmetic is the same at any world size.
            self._nonfinite_episodes += episodes.drop_nonfinite()
            horizon, rows = ranks.maxima([episodes.mask.shape[1], episodes.most_valid_steps])
            episodes = episodes.padded_to(horizon)
            episodes.pack_rows = rows
        return episodes

    def _record_iteration(self, before: Episodes, after: Episodes, timings: dict[str, float]) -> None:
        (dropped,) = self._ranks.sums([self._nonfinite_episodes])
        self._nonfinite_episodes = 0
        self.logger.record("rollout/nonfinite_episodes", int(dropped))
        if dropped:
            warnings.warn(
                f"MAML: dropped {int(dropped)} episodes with non-finite rewards or observations "
                "this meta-iteration",
                stacklevel=3,
            )
        means = self._episode_means(before, after)
        for name, value in means.items():
            if not (np.isnan(value) and name.startswith(("meta/success", "meta/collision"))):
                self.logger.record(name, value)
        for name, seconds in timings.items():
            self.logger.record(f"time/{name}_s", seconds)
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/iterations", self._n_updates, exclude="tensorboard")
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")

    def _episode_means(self, before: Episodes, after: Episodes) -> dict[str, float]:
        """The iteration's episode statistics over every rank's episodes (NaN where there are none):
        means of returns and lengths over kept episodes, of the success and collision flags where set."""
        columns: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, episodes in (("before", before), ("after", after)):
            kept = np.ones(episodes.mask.shape[::2], bool) if episodes.dropped is None else ~episodes.dropped
            columns[f"meta/return_{name}"] = (episodes.returns, kept)
            columns[f"meta/success_{name}"] = (episodes.success, ~np.isnan(episodes.success))
            columns[f"meta/collision_{name}"] = (episodes.collision, ~np.isnan(episodes.collision))
            if name == "after":
                columns["rollout/ep_len_mean"] = (episodes.lengths, kept)
        sums = self._ranks.sums(
            [x for values, where in columns.values() for x in (values[where].sum(), where.sum())]
        )
        means = {
            name: float(sums[2 * i] / sums[2 * i + 1]) if sums[2 * i + 1] else float("nan")
            for i, name in enumerate(columns)
        }
        means["rollout/ep_rew_mean"] = means["meta/return_after"]
        return means

    # --- public API ------------------------------------------------------------------------------
    def learn(
        self: SelfMAML,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "MAML",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
        n_meta_iterations: int | None = None,
    ) -> SelfMAML:
        """Meta-train until ``total_timesteps`` real env transitions (inner and validation sampling
        alike) have been stepped, or ``n_meta_iterations`` meta-iterations have run, whichever comes
        first; with neither, the paper's ``PAPER_META_ITERATIONS`` (200). A meta-iteration that has
        started is finished.

        :param total_timesteps: number of env transitions to train on (None: no transition budget)
        :param callback: callback(s) called at every vectorized env step
        :param log_interval: dump the logs every ``log_interval`` meta-iterations
        :param tb_log_name: the name of the run for TensorBoard logging
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich
        :param n_meta_iterations: number of meta-iterations to run (None: no iteration budget)
        """
        if self.env is None:
            raise ValueError("this MAML model has no env: pass one to MAML.load(..., env=) or set_env()")
        if total_timesteps is None and n_meta_iterations is None:
            n_meta_iterations = PAPER_META_ITERATIONS
        if n_meta_iterations is not None and (
            not isinstance(n_meta_iterations, (int, np.integer)) or isinstance(n_meta_iterations, bool)
        ):
            raise TypeError(f"n_meta_iterations must be an integer, got {n_meta_iterations!r}")
        if n_meta_iterations is not None and n_meta_iterations < 1:
            raise ValueError(f"n_meta_iterations must be >= 1, got {n_meta_iterations!r}")
        if total_timesteps is None:
            # The most transitions the iterations can step (every episode a whole horizon long): the
            # iteration budget then always ends the run first.
            limit = episode_step_limit(self.env)
            rounds = (self.num_inner_steps + 1) * self.meta_batch_size * self.fast_batch_size
            total_timesteps = n_meta_iterations * rounds * limit
        # A float such as 1e6 is fine, as with SB3's algorithms.
        if not _is_real(total_timesteps):
            raise TypeError(f"total_timesteps must be a number, got {total_timesteps!r}")
        if not 1 <= total_timesteps < np.inf:
            raise ValueError(f"total_timesteps must be a finite number >= 1, got {total_timesteps!r}")
        total_timesteps = int(total_timesteps)
        iterations_at_start = self._n_updates
        if not self._ranks.is_main:  # rank 0 alone logs and runs the callbacks; it decides when to stop
            callback, progress_bar = None, False
            self.set_logger(Logger(folder=None, output_formats=[]))
        self._broadcast_parameters()
        with self.using_torch_threads():
            resets = reset_num_timesteps or self._last_obs is None  # _setup_learn then resets the env
            total_timesteps, callback = self._setup_learn(
                total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
            )
            if resets:
                self._seed_reset_pending = None
            self._restore_rng_state()  # after _setup_learn's reset, which draws from the env's generators
            callback.on_training_start(locals(), globals())
            while self.num_timesteps < total_timesteps and (
                n_meta_iterations is None or self._n_updates - iterations_at_start < n_meta_iterations
            ):
                if not self._meta_iteration(callback):
                    break
                release_freed_memory()  # the iteration's batches and curvature data are freed now
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                if n_meta_iterations is not None:  # the budget nearer its end sets the schedules' progress
                    done = (self._n_updates - iterations_at_start) / n_meta_iterations
                    self._current_progress_remaining = min(self._current_progress_remaining, 1.0 - done)
                if log_interval is not None and self._n_updates % log_interval == 0:
                    self.logger.dump(step=self.num_timesteps)
            callback.on_training_end()
        return self

    def _broadcast_parameters(self) -> None:
        """Rank 0's policy (and value net) and episode seed on every rank, so that all ranks start from the
        same model and draw the same tasks (a collective: ``learn`` runs it on every rank)."""
        if self._ranks.world_size == 1:
            return
        self._episode_seed = int(self._ranks.broadcast_object(self._episode_seed))
        with th.no_grad():
            for tensor in self.policy.state_dict().values():
                tensor.copy_(self._ranks.broadcast(tensor))

    @contextlib.contextmanager
    def using_torch_threads(self) -> Iterator[None]:
        """Run the block on ``torch_threads`` torch threads (restored afterwards, also on errors); used by
        ``learn``, ``adapt`` and ``evaluate_adaptation``, so their figures do not depend on the caller's
        thread setting. ``torch_threads=None`` leaves torch's setting alone."""
        before = th.get_num_threads()
        if self.torch_threads is not None:
            th.set_num_threads(self.torch_threads)
        try:
            yield
        finally:
            th.set_num_threads(before)

    def adapt(
        self,
        task_or_env: Any,
        num_steps: int | None = None,
        n_episodes: int | None = None,
        fast_lr: float | None = None,
    ) -> AdaptedPolicy:
        """Adapt the meta-policy to one task: sample ``n_episodes`` fresh episodes, take an inner step,
        ``num_steps`` times. A task object is set on this model's env; an env is used as it is, so it
        must have a task set (``reset_task``): an env that offers ``get_task`` and returns None would
        draw a fresh task at every reset, and adapting across random tasks raises ValueError. The env's
        observation and action spaces must equal the model's. Counts no timesteps and leaves the
        model's parameters unchanged.

        :param task_or_env: a task (as returned by ``sample_tasks``) or a gymnasium Env / VecEnv
        :param num_steps: number of inner steps (default ``num_inner_steps``; 0 gives the meta-policy)
        :param n_episodes: episodes per step (default ``fast_batch_size``)
        :param fast_lr: inner step size (default: the learned per-parameter sizes with
            ``learn_fast_lr``, else the current value of the ``fast_lr`` schedule); a float replaces either
        """
        env, tasks = self._adaptation_env(task_or_env)
        num_steps = self.num_inner_steps if num_steps is None else num_steps
        with self.using_torch_threads():
            path = adaptation_path(self, env, tasks, num_steps, n_episodes, fast_lr, sample_last=False)
            *_, (_, adapted, _) = path
        return AdaptedPolicy(self.policy, adapted[0])

    def _adaptation_env(self, task_or_env: Any) -> tuple[VecEnv, list[Any]]:
        if isinstance(task_or_env, (gym.Env, VecEnv)):
            env = self._wrap_env(task_or_env, self.verbose)
            self._check_spaces(env)
            if _vec_has(env, "get_task") and any(task is None for task in env.env_method("get_task")):
                raise ValueError(
                    "adapt(env): the env has no task set (get_task() is None), so every reset would "
                    "draw a new task; set one first with env.reset_task(task), or pass the task itself"
                )
            return env, [None]
        return self._get_sampler().env, [task_or_env]

    def _check_spaces(self, env: VecEnv) -> None:
        for name in ("observation_space", "action_space"):
            if getattr(env, name) != getattr(self, name):
                raise ValueError(
                    f"the env's {name} {getattr(env, name)} differs from the model's {getattr(self, name)}"
                )

    def evaluation_env(self, env: GymEnv | None = None) -> VecEnv:
        """The VecEnv to evaluate in: ``env`` wrapped if given (its spaces must equal the model's), else
        the model's env."""
        if env is not None:
            check_meta_env(env)
            vec_env = self._wrap_env(env, self.verbose)
            self._check_spaces(vec_env)
            return vec_env
        return self._get_sampler().env


_TMP_SUFFIX = ".tmp"


def _remove_stale_temporaries(target: Path) -> None:
    """Delete what killed saves of ``target`` left beside it (``.<name>.<pid>.*.tmp``): a save that finishes
    renames its temporary file, so one whose process is gone is an interrupted save. A temporary of a
    process still running (another save of the same path under way) is left alone."""
    prefix = f".{target.name}."
    for stale in target.parent.glob(f"{glob.escape(prefix)}*{_TMP_SUFFIX}"):
        pid = stale.name[len(prefix) :].partition(".")[0]
        if pid.isdigit() and _process_alive(int(pid)):
            continue
        stale.unlink(missing_ok=True)


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # this process saves one file at a time: its own leftovers are stale
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_NN_ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "Sigmoid", "GELU", "SiLU", "Softplus", "Identity")


def _literal_policy_kwargs(field: Any) -> dict[str, Any]:
    """``policy_kwargs`` rebuilt from an SB3 zip's readable text of them: Python literals
    (``ast.literal_eval``) and ``torch.nn`` activations by class name; anything else is a ValueError."""
    import ast

    if field is None:
        return {}
    if not isinstance(field, dict):
        return dict(field)
    kwargs: dict[str, Any] = {}
    for key, text in field.items():
        if key.startswith(":"):
            continue
        if not isinstance(text, str):  # already plain JSON
            kwargs[key] = text
            continue
        name = text.removeprefix("<class '").removesuffix("'>").rpartition(".")[2]
        if text.startswith("<class 'torch.nn.modules.") and name in _NN_ACTIVATIONS:
            kwargs[key] = getattr(th.nn, name)
            continue
        try:
            kwargs[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError) as error:
            raise ValueError(
                f"policy_kwargs[{key!r}] = {text} is not a literal: pass policy_kwargs= to load_untrusted"
            ) from error
    return kwargs


def _is_real(value: Any) -> bool:
    """A real number (Python or numpy, e.g. np.float32), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _dtype_name(dtype: str | th.dtype | None) -> str | None:
    """The name of a floating torch dtype ("bfloat16"), kept as a string so that it saves as one."""
    if dtype is None:
        return None
    candidate = getattr(th, dtype, None) if isinstance(dtype, str) else dtype
    if not isinstance(candidate, th.dtype) or not candidate.is_floating_point:
        raise ValueError(
            f"curvature_dtype must be None or a floating torch dtype (or its name), got {dtype!r}"
        )
    return str(candidate).removeprefix("torch.")


def _as_dtype(name: str | None) -> th.dtype | None:
    return None if name is None else getattr(th, name)


# What _check_hyperparameters reads: the constructor's arguments, which are also the model's attributes.
_HYPERPARAMETERS = (
    "fast_lr", "learn_fast_lr", "fast_lr_learning_rate", "num_inner_steps", "meta_batch_size",
    "fast_batch_size", "gamma", "gae_lambda", "max_kl",
    "cg_iters", "cg_damping", "ls_max_steps", "ls_backtrack_ratio", "inner_loss", "baseline",
    "valid_baseline", "vf_learning_rate", "vf_epochs", "vf_batch_size", "cg_subsample", "torch_threads",
)  # fmt: skip


def _check_hyperparameters(args: dict[str, Any]) -> None:
    """ValueError/TypeError naming the first invalid constructor argument."""
    fast_lr = args["fast_lr"]
    if not callable(fast_lr) and not (_is_real(fast_lr) and 0 < fast_lr < np.inf):
        raise ValueError(f"fast_lr must be a positive finite float or a schedule, got {fast_lr!r}")
    if not isinstance(args["learn_fast_lr"], (bool, np.bool_)):
        raise TypeError(f"learn_fast_lr must be a bool, got {args['learn_fast_lr']!r}")
    if args["learn_fast_lr"] and callable(fast_lr):
        raise ValueError("learn_fast_lr needs a float fast_lr (the step sizes' start), not a schedule")
    if args["learn_fast_lr"] and args["num_inner_steps"] == 0:
        raise ValueError("learn_fast_lr needs num_inner_steps >= 1: with no inner step there is no step size")
    meta_lr = args["fast_lr_learning_rate"]
    if not (_is_real(meta_lr) and 0 < meta_lr < np.inf):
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
        if not _is_real(value) or not ok(value):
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
    if not (_is_real(vf_lr) and 0 < vf_lr < np.inf):
        raise ValueError(f"vf_learning_rate must be a positive finite float, got {vf_lr!r}")
    if args["inner_loss"] not in INNER_LOSSES:
        raise ValueError(f"inner_loss must be one of {INNER_LOSSES}, got {args['inner_loss']!r}")
