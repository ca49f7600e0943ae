"""What MAML and ProMP share, as one base class: building from an env id or env (data-parallel under
torchrun), the policy and its derivative engine, Meta-SGD's step sizes, the value baseline, the inner loop,
a meta-iteration's sampling and inner steps, ``learn`` with its two budgets, and ``adapt``. A subclass
gives its outer step (``_outer_step``) and names the hyperparameters its checks read."""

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

from sb3_maml.common.adaptation import AdaptedPolicy, adaptation_path
from sb3_maml.common.batch import Batch, kept_tasks
from sb3_maml.common.context import CONTEXT
from sb3_maml.common.derivatives import derivatives_for
from sb3_maml.common.distributed import Ranks, from_environment
from sb3_maml.common.env_util import VecEnvClass, check_meta_env, make_meta_vec_env
from sb3_maml.common.hyperparameters import SHARED_RULES, Rule, check_budget, check_hyperparameters
from sb3_maml.common.inner_loop import InnerLoop, InnerStep
from sb3_maml.common.iteration_seeds import IterationSeeds
from sb3_maml.common.meta_sampling import MetaSamplingMixin
from sb3_maml.common.policies import HEAD, MAMLPolicy
from sb3_maml.common.sampler import TaskSampler, episode_step_limit
from sb3_maml.common.saving import SavingMixin
from sb3_maml.common.value_baseline import ValueBaseline

SelfMetaAlgorithm = TypeVar("SelfMetaAlgorithm", bound="MetaAlgorithm")

PAPER_META_ITERATIONS = 200  # what learn() runs with no budget: the MAML paper's 200 meta-iterations


class MetaAlgorithm(SavingMixin, MetaSamplingMixin):
    """The shared part of the meta-learners (see module docstring); the parameters are ``MAML``'s."""

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MAMLPolicy}
    policy: MAMLPolicy
    # The rules of the constructor's arguments (also the model's attributes): a subclass adds its own.
    _hyperparameter_rules: ClassVar[dict[str, Rule]] = SHARED_RULES
    first_order: bool = False
    _adapted: th.Tensor | None = None  # what the inner loop adapts (``_adapted_mask``)

    def __init__(
        self,
        policy: str | type[MAMLPolicy],
        env: GymEnv | str | None,
        fast_lr: float | Schedule,
        num_inner_steps: int,
        meta_batch_size: int,
        fast_batch_size: int,
        gamma: float,
        gae_lambda: float,
        inner_loss: str,
        normalize_advantages: bool,
        baseline: str,
        valid_baseline: str | None,
        vf_learning_rate: float,
        vf_epochs: int,
        vf_batch_size: int,
        policy_kwargs: dict[str, Any] | None,
        tensorboard_log: str | None,
        verbose: int,
        seed: int | None,
        device: th.device | str,
        torch_threads: int | None,
        env_kwargs: dict[str, Any] | None,
        vec_env_cls: VecEnvClass | None,
        learn_fast_lr: bool = False,
        fast_lr_learning_rate: float = 0.01,
        adapted_params: str = "all",
        context_size: int = 0,
        _init_setup_model: bool = True,
    ) -> None:
        shared = {
            "fast_lr": fast_lr, "learn_fast_lr": learn_fast_lr,
            "adapted_params": adapted_params, "context_size": context_size,
            "fast_lr_learning_rate": fast_lr_learning_rate, "num_inner_steps": num_inner_steps,
            "meta_batch_size": meta_batch_size,
            "fast_batch_size": fast_batch_size, "gamma": gamma, "gae_lambda": gae_lambda,
            "inner_loss": inner_loss, "baseline": baseline, "valid_baseline": valid_baseline,
            "vf_learning_rate": vf_learning_rate, "vf_epochs": vf_epochs, "vf_batch_size": vf_batch_size,
            "torch_threads": torch_threads,
        }  # fmt: skip
        check_hyperparameters(shared, SHARED_RULES)
        # numpy reals (np.float32 from a YAML or a sweep) become floats: SB3's schedules want floats.
        fast_lr = fast_lr if callable(fast_lr) else float(fast_lr)
        gamma, gae_lambda, vf_learning_rate = map(float, (gamma, gae_lambda, vf_learning_rate))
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
        self.adapted_params = adapted_params
        self.context_size = int(context_size)
        self.num_inner_steps = num_inner_steps
        self.meta_batch_size = meta_batch_size
        self.fast_batch_size = fast_batch_size
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.torch_threads = torch_threads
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
        # Again here: load(..., name=value) sets attributes without the constructor.
        rules = self._hyperparameter_rules
        check_hyperparameters({name: getattr(self, name) for name in rules}, rules)
        self.learning_rate = self.fast_lr  # the schedule follows fast_lr, also when load overrides it
        self._setup_lr_schedule()
        # Not set_random_seed: on load that would discard the generators the zip carries.
        self._seed(self.seed)
        self._ranks.task_slice(self.meta_batch_size)  # every rank needs a task
        if self._episode_seed is None:  # a loaded model keeps the one it saved
            seed = self.seed if self.seed is not None else np.random.SeedSequence().generate_state(1)[0]
            self._episode_seed = int(seed)
        if "context_size" in self.policy_kwargs:
            raise ValueError(f"pass context_size to {type(self).__name__}, not in policy_kwargs")
        context: dict[str, Any] = {"context_size": self.context_size} if self.context_size else {}
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs, **context
        )
        if not isinstance(self.policy, MAMLPolicy):
            raise TypeError(
                f"{type(self).__name__} needs a MAMLPolicy (or subclass), got {type(self.policy).__name__}"
            )
        self.policy = self.policy.to(self.device)
        self._adapted = self._adapted_mask()
        # The derivative engine, chosen once: closed form for a plain MLP, autograd otherwise.
        self.derivatives = derivatives_for(self.policy)
        self.fast_lr_optimizer = None  # an algorithm that learns the step sizes makes their optimizer
        if (
            self.learn_fast_lr
        ):  # a Parameter, not a buffer: dtype and device moves keep an optimizer's reference
            n_params = self.policy.get_flat_actor_params().numel()
            fast_lr = self.fast_lr
            assert not callable(fast_lr)  # check_hyperparameters: learn_fast_lr needs a float fast_lr
            log_fast_lr = th.full((n_params,), float(np.log(fast_lr)), device=self.device)
            self.policy.log_fast_lr = th.nn.Parameter(log_fast_lr, requires_grad=False)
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
        if self._adapted is not None:  # ANIL / CAVIA: a step size of 0 on what does not adapt
            step_size = step_size * self._adapted
        return InnerLoop(self.derivatives, step_size, self.inner_loss)

    def _adapted_mask(self) -> th.Tensor | None:
        """1 on the flat actor parameters the inner loop adapts, 0 elsewhere [P]; None: all of them."""
        if self.adapted_params == "all":
            return None
        prefixes = HEAD if self.adapted_params == "head" else (CONTEXT,)
        mask = self.policy.actor_mask(prefixes)
        if not bool(mask.any()):
            raise ValueError(
                f"adapted_params={self.adapted_params!r}: the policy {type(self.policy).__name__} has no "
                f"actor parameters named {' or '.join(prefixes)}*"
            )
        return mask

    def meta_trained(self, direction: th.Tensor) -> th.Tensor:
        """``direction`` [P] without its context entries: the outer step moves the network only, so the
        meta-policy's context stays 0 (CAVIA); unchanged otherwise."""
        if self.adapted_params != "context":
            return direction
        assert self._adapted is not None  # set for adapted_params="context" by _setup_model
        return direction * (1 - self._adapted).to(direction.dtype)

    def _outer_step(
        self,
        inner_loop: InnerLoop,
        theta: th.Tensor,
        steps: list[InnerStep],
        valid_batch: Batch,
        seeds: IterationSeeds,
        block: slice,
    ) -> None:
        """The algorithm's update of the meta-parameters from ``theta``, on the inner steps taken from it
        and the validation batch of this rank's ``block`` of tasks."""
        raise NotImplementedError

    def _meta_iteration(self, callback: BaseCallback) -> bool:
        """Sample, adapt, sample again, the outer step; False if a callback stopped training. Data-parallel,
        this rank does its block of the tasks and the reductions make the step the whole meta-batch's."""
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
                f"{type(self).__name__}: every task lost all its episodes to non-finite data; no step taken",
                stacklevel=2,
            )
            self._n_updates += 1
            self.logger.record("train/step_accepted", 0)
            self._record_iteration(first_episodes or valid_episodes, valid_episodes, timings)
            return True
        self._outer_step(inner_loop, theta, steps, valid_batch, seeds, block)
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
        self: SelfMetaAlgorithm,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
        n_meta_iterations: int | None = None,
    ) -> SelfMetaAlgorithm:
        """Meta-train until ``total_timesteps`` real env transitions (inner and validation sampling
        alike) have been stepped, or ``n_meta_iterations`` meta-iterations have run, whichever comes
        first; with neither, the paper's ``PAPER_META_ITERATIONS`` (200). A meta-iteration that has
        started is finished.

        :param total_timesteps: number of env transitions to train on (None: no transition budget)
        :param callback: callback(s) called at every vectorized env step
        :param log_interval: dump the logs every ``log_interval`` meta-iterations
        :param tb_log_name: the name of the run for TensorBoard logging (default: the class name)
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich
        :param n_meta_iterations: number of meta-iterations to run (None: no iteration budget)
        """
        if self.env is None:
            raise ValueError(
                f"this {type(self).__name__} model has no env: pass one to load(..., env=) or set_env()"
            )
        if total_timesteps is None and n_meta_iterations is None:
            n_meta_iterations = PAPER_META_ITERATIONS
        most = None
        if total_timesteps is None:  # the most the iterations can step: the iteration budget ends the run
            rounds = (self.num_inner_steps + 1) * self.meta_batch_size * self.fast_batch_size
            most = rounds * episode_step_limit(self.env)
        total_timesteps = check_budget(total_timesteps, n_meta_iterations, most)
        iterations_at_start = self._n_updates
        tb_log_name = type(self).__name__ if tb_log_name is None else tb_log_name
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
            if reset_num_timesteps:  # a new run; continuing one keeps counting (its zip saves the start)
                self._run_start_iteration = self._n_updates
            self._restore_rng_state()  # after _setup_learn's reset, which draws from the env's generators
            callback.on_training_start(locals(), globals())
            while self.num_timesteps < total_timesteps and (
                n_meta_iterations is None or self._n_updates - iterations_at_start < n_meta_iterations
            ):
                if not self._meta_iteration(callback):
                    break
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                if n_meta_iterations is not None:  # the budget nearer its end sets the schedules' progress
                    done = (self._n_updates - iterations_at_start) / n_meta_iterations
                    self._current_progress_remaining = min(self._current_progress_remaining, 1.0 - done)
                if log_interval is not None and self._n_updates % log_interval == 0:
                    self.logger.dump(step=self.num_timesteps)
            callback.on_training_end()
        return self

    @property
    def meta_iterations_this_run(self) -> int:
        """Meta-iterations since ``learn`` last reset ``num_timesteps`` (a run continued from a checkpoint
        with ``reset_num_timesteps=False`` counts on): what ``StopAfterMetaIterations`` budgets."""
        return self._n_updates - getattr(self, "_run_start_iteration", 0)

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
