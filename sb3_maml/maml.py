"""MAML-TRPO: model-agnostic meta-learning with a policy-gradient inner loop and a TRPO outer loop."""

from __future__ import annotations

import time
import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.adaptation import AdaptedPolicy, adaptation_path
from sb3_maml.derivative_engines import derivatives_for
from sb3_maml.distributed import Ranks, from_environment
from sb3_maml.episode_seeds import IterationSeeds
from sb3_maml.hyperparameters import (
    HYPERPARAMETERS,
    as_dtype,
    check_budget,
    check_hyperparameters,
    dtype_name,
)
from sb3_maml.inner_loop import InnerLoop
from sb3_maml.malloc import release_freed_memory
from sb3_maml.meta_env import check_meta_env
from sb3_maml.meta_objective import MetaObjective, kept_tasks
from sb3_maml.meta_sampling import MetaSamplingMixin
from sb3_maml.policies import MAMLPolicy
from sb3_maml.sampler import TaskSampler, episode_step_limit
from sb3_maml.saving import SavingMixin
from sb3_maml.trpo import trpo_step
from sb3_maml.value_baseline import ValueBaseline
from sb3_maml.vec_envs import VecEnvClass, make_meta_vec_env

SelfMAML = TypeVar("SelfMAML", bound="MAML")

PAPER_META_ITERATIONS = 200  # what learn() runs with no budget: the paper's 200 meta-iterations


class MAML(SavingMixin, MetaSamplingMixin):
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
        check_hyperparameters(locals())
        curvature_dtype = dtype_name(curvature_dtype)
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
        check_hyperparameters({name: getattr(self, name) for name in HYPERPARAMETERS})
        self.curvature_dtype = dtype_name(self.curvature_dtype)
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
            fast_lr = self.fast_lr
            assert not callable(fast_lr)  # check_hyperparameters: learn_fast_lr needs a float fast_lr
            log_fast_lr = th.full((n_params,), float(np.log(fast_lr)), device=self.device)
            self.policy.log_fast_lr = th.nn.Parameter(log_fast_lr, requires_grad=False)
            self.fast_lr_optimizer = th.optim.Adam([self.policy.log_fast_lr], lr=self.fast_lr_learning_rate)
        self.value_baseline = None
        if "value_net" in self._baselines():
            self.value_baseline = ValueBaseline(
                self.policy, self.vf_learning_rate, self.vf_epochs, self.vf_batch_size, self._ranks
            )
        self._sampler = None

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
        assert self.fast_lr_optimizer is not None  # train steps alpha with learn_fast_lr only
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
        assert self._episode_seed is not None  # set by _setup_model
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
            as_dtype(self.curvature_dtype),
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
        most = None
        if total_timesteps is None:  # the most the iterations can step: the iteration budget ends the run
            rounds = (self.num_inner_steps + 1) * self.meta_batch_size * self.fast_batch_size
            most = rounds * episode_step_limit(self.env)
        total_timesteps = check_budget(total_timesteps, n_meta_iterations, most)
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
