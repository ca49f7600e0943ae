"""PEARL: off-policy meta-RL with a probabilistic context variable, on SB3's SAC."""

from __future__ import annotations

import io
import pickle
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar, TypeVar, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update, set_random_seed
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.sac import SAC
from torch.nn import functional as F

from sb3_maml.common.env_util import check_meta_env, make_meta_vec_env
from sb3_maml.common.hyperparameters import Rule, check_hyperparameters, count, flag, in_range, positive
from sb3_maml.common.sampler import Episodes
from sb3_maml.common.saving import CheckpointMixin
from sb3_maml.common.zip_checks import check_checkpoint, read_checkpoint_data
from sb3_maml.pearl.adaptation import LatentSampler, PosteriorPolicy, context_rows, posterior_path
from sb3_maml.pearl.buffers import TaskReplayBuffers
from sb3_maml.pearl.encoder import kl_to_unit_prior
from sb3_maml.pearl.policies import PEARLPolicy

SelfPEARL = TypeVar("SelfPEARL", bound="PEARL")

PEARL_RULES: dict[str, Rule] = {
    "latent_dim": count(1),
    "n_train_tasks": count(1),
    "meta_batch_size": count(1),
    "batch_size": count(1),
    "embedding_batch_size": count(1),
    "n_initial_steps": count(1),
    "n_tasks_sample": count(1),
    "n_steps_prior": count(0),
    "n_steps_posterior": count(0),
    "n_extra_rl_steps_posterior": count(0),
    "gradient_steps": count(1),
    "buffer_size": count(1),
    "kl_lambda": in_range(lambda v: 0 <= v < np.inf),
    "reward_scale": positive(),
    "reward_decoder_coef": in_range(lambda v: 0 <= v < np.inf),
    "context_lr": positive(),
    "tau": in_range(lambda v: 0 < v <= 1),
    "gamma": in_range(lambda v: 0 <= v <= 1),
    "use_next_obs_in_context": flag,
}
# Set on PEARL itself (the policy is built from them), never in policy_kwargs.
OWN_POLICY_ARGS = ("latent_dim", "use_next_obs_in_context", "context_obs", "context_lr")


class PEARL(CheckpointMixin, SAC):
    """
    Probabilistic Embeddings for Actor-critic RL (Rakelly et al. 2019, "Efficient Off-Policy
    Meta-Reinforcement Learning via Probabilistic Context Variables", Algorithm 1): SAC whose actor and
    critics read a latent task variable z, inferred from a task's transitions by a permutation-invariant
    encoder (a product of Gaussian factors); the critic's loss and a KL to the unit prior (weight
    ``kl_lambda``) train the encoder. Meta-training keeps a fixed set of ``n_train_tasks`` tasks of the
    train split, one RL replay buffer and one encoder buffer (the last collection only) per task; each
    iteration collects on ``n_tasks_sample`` of them (z from the prior, then from the posterior), then
    takes ``gradient_steps`` steps on ``meta_batch_size`` tasks of ``batch_size`` rows each, z drawn from
    the posterior of ``embedding_batch_size`` context transitions per task.

    Differences from the paper's code: today's SAC (twin Q-networks with target networks and a learned
    entropy coefficient, SB3's) instead of the 2018 SAC with a state-value network; the tasks collected on
    in one iteration are distinct; a phase collects whole episodes until its step count is reached
    instead of cutting the last one. Test-time adaptation (``adapt``) infers z from fresh episodes only.

    :param policy: ``"MlpPolicy"`` (``PEARLPolicy``) or a subclass of it
    :param env: an env id or env with the task API (``sample_tasks(n, split=)``, ``reset_task``), Box
        observations and actions
    :param learning_rate: the actor's, critics' and entropy coefficient's Adam step size (PEARL: 3e-4)
    :param buffer_size: transitions kept per training task (PEARL: 1e6)
    :param batch_size: RL rows per task in a gradient step (PEARL: 256)
    :param tau: the target networks' Polyak coefficient (PEARL: 0.005)
    :param gamma: discount factor (PEARL: 0.99)
    :param gradient_steps: gradient steps per iteration (PEARL: 2000)
    :param ent_coef: SAC's entropy coefficient, ``"auto"`` to learn it
    :param target_entropy: the entropy target when learning it (``"auto"``: -dim(A))
    :param latent_dim: the size of z (PEARL: 5)
    :param n_train_tasks: training tasks drawn once from the train split (PEARL: 100-130)
    :param meta_batch_size: tasks per gradient step (PEARL: 16)
    :param embedding_batch_size: context transitions per task in a gradient step (PEARL: 64)
    :param n_initial_steps: steps collected with z from the prior on every training task whose buffers are
        empty: all of them before the first iteration, and again in a run continued from a zip without its
        replay buffers (PEARL: 2000)
    :param n_tasks_sample: tasks collected on per iteration (PEARL: 5)
    :param n_steps_prior: steps per such task with z from the prior, into both buffers (PEARL: 400)
    :param n_steps_posterior: steps with z from the posterior, into both buffers (PEARL: 0)
    :param n_extra_rl_steps_posterior: steps with z from the posterior, RL buffer only (PEARL: 400)
    :param kl_lambda: the KL term's weight (PEARL: 0.1)
    :param reward_scale: the rewards' scale in the critic's target (PEARL: 5)
    :param context_lr: the encoder's Adam step size (PEARL: 3e-4)
    :param reward_decoder_coef: beyond the paper (0: off): the weight of a reward decoder's squared error
        (``RewardDecoder``: r from s, a, s' and z, z from the posterior of the task's context, rows of its RL
        batch) in the encoder's loss, beside the critics' error and the KL; the decoder's hidden layers are
        ``policy_kwargs["decoder_arch"]`` (default: the encoder's)
    :param use_next_obs_in_context: a context transition is (s, a, r, s') (True) or (s, a, r)
    :param context_obs: the observation entries (indices) that s and s' carry into the context (None: all,
        as the paper). Where observations show what differs between training tasks but not what the
        task hides (CarmlNav's LIDAR shows each layout), the encoder can key z on that instead of on the
        rewards; cutting the context to the entries through which the hidden task acts closes that path.
    :param env_kwargs: keyword arguments of ``gym.make`` for an env id
    :param policy_kwargs: the policy's arguments (``net_arch``, ``encoder_arch``, ...)
    :param tensorboard_log: the log folder for TensorBoard
    :param verbose: 0 silent, 1 info
    :param seed: seed of every generator
    :param device: the device of the networks
    """

    policy_aliases: ClassVar[dict[str, type[PEARLPolicy]]] = {"MlpPolicy": PEARLPolicy}  # type: ignore[assignment]
    # SAC's train_freq (a pickled TrainFreq) is not read by PEARL's loop.
    UNTRUSTED_DEFAULTS: ClassVar[dict[str, Any]] = {"train_freq": 1}
    # MetaCheckpointCallback saves between iterations (at on_rollout_start), never within one.
    trains_in_iterations: ClassVar[bool] = True
    policy: PEARLPolicy
    replay_buffer: TaskReplayBuffers | None  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[PEARLPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        gradient_steps: int = 2000,
        ent_coef: str | float = "auto",
        target_entropy: str | float = "auto",
        latent_dim: int = 5,
        n_train_tasks: int = 100,
        meta_batch_size: int = 16,
        embedding_batch_size: int = 64,
        n_initial_steps: int = 2000,
        n_tasks_sample: int = 5,
        n_steps_prior: int = 400,
        n_steps_posterior: int = 0,
        n_extra_rl_steps_posterior: int = 400,
        kl_lambda: float = 0.1,
        reward_scale: float = 5.0,
        context_lr: float = 3e-4,
        reward_decoder_coef: float = 0.0,
        use_next_obs_in_context: bool = True,
        context_obs: list[int] | None = None,
        env_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        own = {
            "latent_dim": latent_dim, "n_train_tasks": n_train_tasks, "meta_batch_size": meta_batch_size,
            "batch_size": batch_size, "embedding_batch_size": embedding_batch_size,
            "n_initial_steps": n_initial_steps, "n_tasks_sample": n_tasks_sample,
            "n_steps_prior": n_steps_prior, "n_steps_posterior": n_steps_posterior,
            "n_extra_rl_steps_posterior": n_extra_rl_steps_posterior, "gradient_steps": gradient_steps,
            "buffer_size": buffer_size, "kl_lambda": kl_lambda, "reward_scale": reward_scale,
            "context_lr": context_lr, "tau": tau, "gamma": gamma, "reward_decoder_coef": reward_decoder_coef,
            "use_next_obs_in_context": use_next_obs_in_context,
        }  # fmt: skip
        check_hyperparameters(own, PEARL_RULES)
        if isinstance(env, str):
            env = make_meta_vec_env(env, 1, n_tasks_sample, env_kwargs)
        elif env_kwargs is not None:
            raise ValueError("env_kwargs applies to an env id only; pass the env built with them")
        if env is not None:
            check_meta_env(env)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=0,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            gradient_steps=gradient_steps,
            ent_coef=ent_coef,
            target_entropy=target_entropy,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.latent_dim = int(latent_dim)
        self.n_train_tasks = int(n_train_tasks)
        self.meta_batch_size = int(meta_batch_size)
        self.embedding_batch_size = int(embedding_batch_size)
        self.n_initial_steps = int(n_initial_steps)
        self.n_tasks_sample = int(n_tasks_sample)
        self.n_steps_prior = int(n_steps_prior)
        self.n_steps_posterior = int(n_steps_posterior)
        self.n_extra_rl_steps_posterior = int(n_extra_rl_steps_posterior)
        self.kl_lambda = float(kl_lambda)
        self.reward_scale = float(reward_scale)
        self.context_lr = float(context_lr)
        self.reward_decoder_coef = float(reward_decoder_coef)
        self.use_next_obs_in_context = bool(use_next_obs_in_context)
        self.context_obs = context_obs  # checked by the policy, read back from it in _setup_model
        self.train_tasks: list[Any] | None = None
        self.context_buffer: TaskReplayBuffers | None = None
        self._iterations = 0
        self._rng_state: dict[str, Any] | None = None
        self._seed_reset_pending = None
        self._episode_seed: int | None = None
        self._sampler: LatentSampler | None = None
        # A seeded model's first learn seeds the global generators again, so that the same seed gives the
        # same run whatever drew from them between construction and learn (another model, say).
        self._seed_at_learn: int | None = seed
        if _init_setup_model:
            self._setup_model()

    # -- model -----------------------------------------------------------------------------------------

    def _setup_model(self) -> None:
        check_hyperparameters({name: getattr(self, name) for name in PEARL_RULES}, PEARL_RULES)
        if self.n_steps_prior + self.n_steps_posterior == 0:
            raise ValueError(
                "an iteration would leave its tasks' encoder buffers empty: n_steps_prior and "
                "n_steps_posterior are both 0"
            )
        clash = [name for name in OWN_POLICY_ARGS if name in self.policy_kwargs]
        if clash:
            raise ValueError(f"pass {', '.join(clash)} to PEARL, not in policy_kwargs")
        if "reward_decoder" in self.policy_kwargs:
            raise ValueError("set PEARL's reward_decoder_coef, not reward_decoder in policy_kwargs")
        if not isinstance(self.observation_space, spaces.Box) or len(self.observation_space.shape) != 1:
            raise TypeError(f"PEARL needs a flat Box observation space, got {self.observation_space}")
        obs_dim = int(self.observation_space.shape[0])
        act_dim = int(np.prod(self.action_space.shape))  # type: ignore[arg-type]
        if self.replay_buffer is None:  # SB3's setup then builds no buffer of its own
            self.replay_buffer = TaskReplayBuffers(self.n_train_tasks, self.buffer_size, obs_dim, act_dim)
        if self.context_buffer is None:
            # The encoder's buffer holds one collection: the initial steps, or an iteration's phases.
            longest = max(self.n_initial_steps, self.n_steps_prior + self.n_steps_posterior)
            self.context_buffer = TaskReplayBuffers(self.n_train_tasks, longest + 10_000, obs_dim, act_dim)
        saved_kwargs, pending, seed_at_learn = self.policy_kwargs, self._rng_state, self._seed_at_learn
        own = {name: getattr(self, name) for name in OWN_POLICY_ARGS}
        self.policy_kwargs = {**saved_kwargs, **own, "reward_decoder": self.reward_decoder_coef > 0}
        try:
            super()._setup_model()  # SAC's: seeding (with the constructor's seed), the policy, its aliases
        finally:
            # A loaded model keeps its generators and the seed its first learn starts from (a seed set
            # after construction is not the constructor's).
            self.policy_kwargs, self._rng_state, self._seed_at_learn = saved_kwargs, pending, seed_at_learn
        if not isinstance(self.policy, PEARLPolicy):
            raise TypeError(f"PEARL needs a PEARLPolicy (or subclass), got {type(self.policy).__name__}")
        self.context_obs = self.policy.context_obs  # as the policy checked it: a list of ints, or None
        self._sampler = None

    @classmethod
    def load(
        cls: type[SelfPEARL], path: str | Path | io.BufferedIOBase, *args: Any, **kwargs: Any
    ) -> SelfPEARL:  # type: ignore[override]
        """``CheckpointMixin.load``, refusing a zip of another algorithm with a ValueError that names it."""
        if isinstance(path, (str, Path)):
            data = read_checkpoint_data(check_checkpoint(path))
            if not {"n_train_tasks", "latent_dim", "kl_lambda"} <= set(data):
                raise ValueError(f"{path}: not a PEARL zip (no PEARL hyperparameters in its data)")
        return super().load(path, *args, **kwargs)

    def set_random_seed(self, seed: int | None = None) -> None:
        """SB3's, and the first ``learn`` seeds again (``_seed_at_learn``)."""
        super().set_random_seed(seed)
        self._seed_at_learn = seed

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "context_buffer", "_sampler", "_seed_reset_pending"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "policy.encoder_optimizer"], variables

    @property
    def sampler(self) -> LatentSampler:
        """The episode sampler on this model's env (made at first use; an env set later makes a new one)."""
        assert self.env is not None
        if self._sampler is None or self._sampler.env is not self.env:
            self._sampler = LatentSampler(self.env, self.policy)
        return self._sampler

    # -- replay buffers --------------------------------------------------------------------------------

    def save_replay_buffer(self, path: str | Path | io.BufferedIOBase) -> None:
        """Both buffer sets (RL and encoder) in one pickle, as SB3's ``save_replay_buffer``."""
        save_to_pkl(
            path, {"replay_buffer": self.replay_buffer, "context_buffer": self.context_buffer}, self.verbose
        )

    def load_replay_buffer(
        self, path: str | Path | io.BufferedIOBase, truncate_last_traj: bool = True
    ) -> None:
        """Load buffers saved by ``save_replay_buffer``; a truncated, foreign or mismatched file is a
        ValueError that names it (the model's buffers are then unchanged)."""
        try:
            data = load_from_pkl(path, self.verbose)
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, ValueError) as err:
            raise ValueError(f"{path}: not a readable replay buffer file ({err})") from err
        buffers = (
            [data.get(key) for key in ("replay_buffer", "context_buffer")] if isinstance(data, dict) else []
        )
        if len(buffers) != 2 or not all(isinstance(b, TaskReplayBuffers) for b in buffers):
            raise ValueError(f"{path}: not a PEARL replay buffer file (saved by PEARL.save_replay_buffer)")
        rl, context = cast(list[TaskReplayBuffers], buffers)
        assert isinstance(self.replay_buffer, TaskReplayBuffers)
        if (rl.n_tasks, rl.obs_dim, rl.act_dim) != (
            self.n_train_tasks,
            self.replay_buffer.obs_dim,
            self.replay_buffer.act_dim,
        ):
            raise ValueError(
                f"{path}: buffers of {rl.n_tasks} tasks with obs/action sizes {rl.obs_dim}/{rl.act_dim}; "
                f"this model has {self.n_train_tasks} tasks, "
                f"{self.replay_buffer.obs_dim}/{self.replay_buffer.act_dim}"
            )
        self.replay_buffer, self.context_buffer = rl, context

    # -- collection ------------------------------------------------------------------------------------

    def _draw_train_tasks(self) -> list[Any]:
        assert self.env is not None
        tasks = self.env.env_method("sample_tasks", self.n_train_tasks, split="train", indices=[0])[0]
        if len(tasks) != self.n_train_tasks:
            raise ValueError(f"the env's sample_tasks gave {len(tasks)} tasks for {self.n_train_tasks}")
        return list(tasks)

    def _collect(
        self, task_ids: np.ndarray, n_steps: int, posterior: bool, to_context: bool, callback: BaseCallback
    ) -> bool:
        """Collect whole episodes on each task until it has ``n_steps`` new steps, each episode on a fresh z:
        from the prior for its first episode and, with ``posterior``, from the posterior of its encoder
        buffer for the next ones; each episode goes into the task's RL buffer (and encoder buffer) as it
        ends. The tasks step together, one env slot each. False if a callback stopped training."""
        assert (
            self.train_tasks is not None
            and self.replay_buffer is not None
            and self.context_buffer is not None
        )
        rl, context = self.replay_buffer, self.context_buffer
        slots = self.sampler.env.num_envs
        for start in range(0, len(task_ids), slots):
            chunk = task_ids[start : start + slots]

            def next_z(i: int, episode: int, chunk: np.ndarray = chunk) -> th.Tensor:
                if posterior and episode > 0:
                    mu, var = (x[0] for x in self._posterior_of_buffers(chunk[i : i + 1]))
                else:
                    mu, var = th.zeros(self.latent_dim), th.ones(self.latent_dim)
                return mu + var.sqrt() * th.randn(self.latent_dim)

            def on_episode(i: int, rows: dict[str, np.ndarray], chunk: np.ndarray = chunk) -> None:
                rl.add(int(chunk[i]), **rows)
                if to_context:
                    context.add(int(chunk[i]), **rows)

            streamed = self.sampler.stream(
                [self.train_tasks[t] for t in chunk], n_steps, next_z, on_episode, self._step_hook(callback)
            )
            if streamed is None:
                return False
            self._episode_returns.extend(streamed.returns)
            self._episode_successes.extend(streamed.successes)
        return True

    def _step_hook(self, callback: BaseCallback) -> Any:
        def on_step(n_real: int, local: dict[str, Any]) -> bool:
            self.num_timesteps += n_real
            callback.update_locals(local)
            return bool(callback.on_step())

        return on_step

    @th.no_grad()
    def _posterior_of_buffers(self, task_ids: np.ndarray) -> tuple[th.Tensor, th.Tensor]:
        assert self.context_buffer is not None
        batch = self.context_buffer.sample(task_ids, self.embedding_batch_size, self.device)
        mu, var = self.policy.encoder.posterior(
            context_rows(batch, self.use_next_obs_in_context, self.context_obs)
        )
        return mu.cpu(), var.cpu()

    def _collect_iteration(self, callback: BaseCallback) -> bool:
        """PEARL's data collection of one iteration, on ``n_tasks_sample`` distinct training tasks."""
        assert self.context_buffer is not None
        ids = np.random.choice(
            self.n_train_tasks, min(self.n_tasks_sample, self.n_train_tasks), replace=False
        )
        for task in ids.tolist():
            self.context_buffer.clear(task)
        return (
            self._collect(ids, self.n_steps_prior, posterior=False, to_context=True, callback=callback)
            and self._collect(ids, self.n_steps_posterior, posterior=True, to_context=True, callback=callback)
            and self._collect(
                ids, self.n_extra_rl_steps_posterior, posterior=True, to_context=False, callback=callback
            )
        )

    # -- training --------------------------------------------------------------------------------------

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """``gradient_steps`` steps of PEARL's losses, each on ``meta_batch_size`` tasks."""
        assert isinstance(self.replay_buffer, TaskReplayBuffers) and self.context_buffer is not None
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        encoder = self.policy.encoder
        logs: dict[str, list[float]] = {
            "actor_loss": [],
            "critic_loss": [],
            "kl_divergence": [],
            "ent_coef": [],
        }
        decoder = self.policy.reward_decoder if self.reward_decoder_coef > 0 else None
        if decoder is not None:
            logs["reward_decoder_loss"] = []
        for _ in range(gradient_steps):
            tasks = np.random.randint(self.n_train_tasks, size=self.meta_batch_size)
            context = self.context_buffer.sample(tasks, self.embedding_batch_size, self.device)
            data = self.replay_buffer.sample(tasks, batch_size, self.device)
            mu, var = encoder.posterior(context_rows(context, self.use_next_obs_in_context, self.context_obs))
            z = mu + var.sqrt() * th.randn_like(mu)  # [T, d], reparameterised: the critic's loss trains it
            kl = kl_to_unit_prior(mu, var).sum()  # summed over tasks, as the reference code
            z_rows = z[:, None, :].expand(-1, batch_size, -1).reshape(-1, self.latent_dim)
            flat = lambda x: x.reshape(-1, x.shape[-1])  # noqa: E731
            obs, next_obs = flat(data.observations), flat(data.next_observations)
            actions, rewards, dones = flat(data.actions), flat(data.rewards), flat(data.dones)
            obs_z, obs_zd = th.cat([obs, z_rows], 1), th.cat([obs, z_rows.detach()], 1)
            next_obs_zd = th.cat([next_obs, z_rows.detach()], 1)

            actions_pi, log_prob = self.actor.action_log_prob(obs_zd)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef = self._entropy_step(log_prob)
            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(next_obs_zd)
                next_q = th.min(
                    th.cat(self.critic_target(next_obs_zd, next_actions), dim=1), dim=1, keepdim=True
                )[0]
                next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
                target_q = self.reward_scale * rewards + (1 - dones) * self.gamma * next_q
            current_q = self.critic(obs_z, actions)
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
            assert isinstance(critic_loss, th.Tensor)
            encoder_loss = critic_loss + self.kl_lambda * kl
            if decoder is not None:
                # The rewards as the env gave them (not scaled): the decoder's target is the task's reward.
                decoder_loss = F.mse_loss(decoder(obs, actions, next_obs, z_rows), rewards)
                encoder_loss = encoder_loss + self.reward_decoder_coef * decoder_loss
                logs["reward_decoder_loss"].append(float(decoder_loss.item()))
            self.policy.encoder_optimizer.zero_grad()
            self.critic.optimizer.zero_grad()
            encoder_loss.backward()
            self.critic.optimizer.step()
            self.policy.encoder_optimizer.step()

            q_pi = th.cat(self.critic(obs_zd, actions_pi), dim=1)
            actor_loss = (ent_coef * log_prob - th.min(q_pi, dim=1, keepdim=True)[0]).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            for name, value in (
                ("actor_loss", actor_loss),
                ("critic_loss", critic_loss),
                ("kl_divergence", kl / len(tasks)),
                ("ent_coef", ent_coef),
            ):
                logs[name].append(float(value.item()))
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in logs.items():
            self.logger.record(f"train/{name}", float(np.mean(values)))

    def _entropy_step(self, log_prob: th.Tensor) -> th.Tensor:
        """SAC's entropy coefficient for this step, learned towards ``target_entropy`` where it is."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return self.ent_coef_tensor
        ent_coef = th.exp(self.log_ent_coef.detach())
        assert isinstance(self.target_entropy, float)
        loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        self.ent_coef_optimizer.zero_grad()
        loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef

    def learn(  # type: ignore[override]
        self: SelfPEARL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PEARL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPEARL:
        """Meta-train until ``total_timesteps`` env transitions have been collected (the initial steps on
        every training task count); an iteration that has started is finished.

        :param log_interval: dump the logs every ``log_interval`` iterations
        """
        if self.env is None:
            raise ValueError("this PEARL model has no env: pass one to load(..., env=) or set_env()")
        if self._seed_at_learn is not None:
            # A seeded model that has not learned since: every generator starts from the seed, the env's at
            # _setup_learn's reset. A zip saved meanwhile carried the env's generators from before that
            # reset, so the loaded model seeds its new env too and restores nothing.
            set_random_seed(self._seed_at_learn)
            self.env.seed(self._seed_at_learn)
            self._rng_state, self._seed_at_learn = None, None
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        self._restore_rng_state()  # after _setup_learn's reset, which draws from the env's generators
        callback.on_training_start(locals(), globals())
        self._episode_returns: list[float] = []
        self._episode_successes: list[float] = []
        if self.train_tasks is None:
            self.train_tasks = self._draw_train_tasks()
        assert self.replay_buffer is not None and self.context_buffer is not None
        # The initial steps on every task whose buffers are empty: all at the start, and all again in a
        # run continued from a zip without its buffers (replay buffers stay out of git).
        empty = np.flatnonzero((self.replay_buffer.sizes == 0) | (self.context_buffer.sizes == 0))
        if len(empty) and not self._collect(
            empty, self.n_initial_steps, posterior=False, to_context=True, callback=callback
        ):
            callback.on_training_end()
            return self
        while self.num_timesteps < total_timesteps:
            callback.on_rollout_start()
            if not self._collect_iteration(callback):
                break
            callback.on_rollout_end()
            self.train(self.gradient_steps, self.batch_size)
            self._iterations += 1
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            if log_interval is not None and self._iterations % log_interval == 0:
                self._log_iteration()
        callback.on_training_end()
        return self

    def _log_iteration(self) -> None:
        elapsed = max((time.time_ns() - self.start_time) / 1e9, 1e-9)
        self.logger.record("time/iterations", self._iterations, exclude="tensorboard")
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        if self._episode_returns:
            self.logger.record("rollout/ep_rew_mean", float(np.mean(self._episode_returns)))
            successes = np.asarray(self._episode_successes)
            if not np.isnan(successes).all():
                self.logger.record("rollout/success_rate", float(np.nanmean(successes)))
        self._episode_returns, self._episode_successes = [], []
        self.logger.dump(step=self.num_timesteps)

    # -- adaptation ------------------------------------------------------------------------------------

    def adapt(self, task_or_env: Any, n_episodes: int = 1) -> PosteriorPolicy:
        """Infer z for one task from ``n_episodes`` fresh episodes in it (posterior sampling: the first with
        z from the prior, each next one with z from the posterior of those before) and return a policy
        acting on that posterior (its mean with ``deterministic=True``, a sample otherwise). Only these
        episodes are read, never the training buffers; no timesteps are counted.

        :param task_or_env: a task (as ``sample_tasks`` returns) set on this model's env, or an env with
            its task set
        :param n_episodes: context episodes (0: the prior)
        """
        if n_episodes < 0:
            raise ValueError(f"n_episodes must be >= 0, got {n_episodes}")
        env, tasks = self._adaptation_env(task_or_env)
        sampler = LatentSampler(env, self.policy) if env is not self.env else self.sampler
        *_, (_, mu, var, _) = posterior_path(sampler, tasks, n_episodes, n_scored=1, sample_last=False)
        return PosteriorPolicy(self.policy, mu[0], var[0])

    def _adaptation_env(self, task_or_env: Any) -> tuple[VecEnv, list[Any]]:
        """A task on this model's env, or an env (its task set) as it is, with its spaces checked."""
        if isinstance(task_or_env, (gym.Env, VecEnv)):
            return self._checked_env(task_or_env), [None]
        if self.env is None:
            raise ValueError("adapting to a task needs the model's env: pass one to load(..., env=)")
        return self.env, [task_or_env]

    def _checked_env(self, env: GymEnv) -> VecEnv:
        check_meta_env(env)
        vec_env = env if isinstance(env, VecEnv) else self._wrap_env(env, self.verbose)
        if vec_env.observation_space != self.observation_space or vec_env.action_space != self.action_space:
            raise ValueError(
                f"the env's spaces ({vec_env.observation_space}, {vec_env.action_space}) must equal the "
                f"model's ({self.observation_space}, {self.action_space})"
            )
        return vec_env

    def posterior_path(
        self, tasks: list[Any], max_episodes: int, n_episodes: int, env: GymEnv | None = None
    ) -> Iterable[tuple[int, th.Tensor, th.Tensor, Episodes | None]]:
        """For k = 0..max_episodes: (k, μ_k, σ²_k [M, d], ``n_episodes`` episodes per task sampled with z
        from q(z | first k context episodes)); the first of stage k's episodes is context episode k + 1."""
        if self.env is None and env is None:
            raise ValueError("evaluating needs an env: pass env= or load the model with one")
        sampler = self.sampler if env is None else LatentSampler(self._checked_env(env), self.policy)
        return posterior_path(sampler, tasks, max_episodes, n_episodes)
