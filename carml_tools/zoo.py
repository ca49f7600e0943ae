"""rl_zoo3 launcher for MAML: ``python -m carml_tools.zoo train|enjoy [rl_zoo3 flags]``.

rl_zoo3 runs any algorithm found in its ``rl_zoo3.utils.ALGOS`` table, so an external algorithm only has
to be added to that table before rl_zoo3's own ``train``/``enjoy`` parse the command line (the pattern
of rl_zoo3's guide for external SBX algorithms, docs/guide/sbx). Everything after the script name is
rl_zoo3's: same flags, same ``logs/<algo>/<env>_<n>/`` folders, same ``<env>.zip`` checkpoints, same
TensorBoard layout.

The algorithm names added are those of ``sb3_maml.META_ALGORITHMS`` (``maml``, ``promp``) and the aliases
of ``ZOO_ALIASES``: ``pretrained``, the ``MAML`` class under a second name so that the MAML paper's
pretrained baseline (``num_inner_steps: 0``, ``zoo_hparams/pretrained.yml``) gets its own
``logs/pretrained/`` and ``trained_agents/pretrained/`` folders. ``python -m carml_tools.zoo algorithms``
prints them (the Makefile's data-parallel check reads it).

Also added: the meta-algorithms' optuna samplers in rl_zoo3's sampler table (``-optimize``); the YAML's
``env_kwargs`` for rl_zoo3's evaluation env, which rl_zoo3 2.9 drops; ``strip_for_acting``, the small copies
that ``make ship`` puts in ``trained_agents/``. And for training on CarmlNav (any algorithm, e.g. ``--algo
ppo``): rl_zoo3 builds a ``DummyVecEnv`` of Monitor-wrapped single envs, a Python loop per step. Through
rl_zoo3's own hook for special vector envs (``ExperimentManager.default_vec_env_cls``) the same envs become
the env's own batched VecEnv where its class declares one (``sb3_maml.common.env_util.auto_vec_env``; for
CarmlNav one ``CarmlNavVecEnv``: same transitions, same env kwargs and seed, episodes still written to
rl_zoo3's monitor file), which is what MAML's sampler is built for and what makes an on-policy baseline with
hundreds of envs affordable. Any other env, or one with an extra ``env_wrapper``, keeps rl_zoo3's default.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

from sb3_maml.common.env_util import auto_vec_env

if TYPE_CHECKING:
    from rl_zoo3.exp_manager import ExperimentManager

SCRIPTS = ("train", "enjoy", "algorithms")
# rl_zoo3's on-policy algorithms, whose policy carries one Adam (``strip_for_acting`` drops its moments).
ON_POLICY = ("ppo", "a2c", "trpo", "ppo_lstm")
# rl_zoo3 names for a registered meta-algorithm under a second name (its own logs/ and trained_agents/).
ZOO_ALIASES = {"pretrained": "maml"}


def zoo_algorithms() -> dict[str, str]:
    """rl_zoo3 name -> the ``sb3_maml.META_ALGORITHMS`` name it runs: every meta-algorithm under its own
    name, and the aliases. These are the algorithms that split a meta-batch over ranks under torchrun."""
    from sb3_maml import META_ALGORITHMS

    return {**{name: name for name in META_ALGORITHMS}, **ZOO_ALIASES}


def register_maml() -> None:
    """Add the meta-algorithms (``zoo_algorithms``) to rl_zoo3's algorithm table and their optuna samplers to
    rl_zoo3's sampler table (idempotent), and register CarmlNav-v0."""
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    import carml_envs  # noqa: F401  (registers CarmlNav-v0, so --gym-packages is optional)
    from sb3_maml import META_ALGORITHMS, OFF_POLICY_META_ALGORITHMS

    samplers = {
        "maml": (sample_maml_params, convert_maml_params),
        "promp": (sample_promp_params, convert_promp_params),
        "pearl": (sample_pearl_params, convert_pearl_params),
    }
    algorithms: dict[str, Any] = {**META_ALGORITHMS, **OFF_POLICY_META_ALGORITHMS}
    for name, algorithm in {**zoo_algorithms(), **{n: n for n in OFF_POLICY_META_ALGORITHMS}}.items():
        ALGOS[name] = algorithms[algorithm]
        if algorithm in samplers:
            HYPERPARAMS_SAMPLER[name], converter = samplers[algorithm]
            # rl_zoo3 types its table by its converters' parameter name (sampled_params); calls by position.
            HYPERPARAMS_CONVERTER[name] = converter  # type: ignore[assignment]


def sample_maml_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl_zoo3's optuna sampler for MAML (``-optimize``): the levers that mattered on CarmlNav
    (docs/misc/results.md):
    the inner step (its size, and whether Meta-SGD learns one per parameter), the trust region, the action
    noise and the advantages' bias-variance trade-off.
    The network stays the paper's 2x100 ReLU. rl_zoo3's objective is its ``TrialEvalCallback``, which
    scores the meta-policy before adaptation; rank the best trials again with ``carml_tools.evaluate``."""
    del n_actions, n_envs, additional_args
    return convert_maml_params(
        {
            "fast_lr": trial.suggest_float("fast_lr", 0.005, 0.3, log=True),
            "learn_fast_lr": trial.suggest_categorical("learn_fast_lr", [False, True]),
            "max_kl": trial.suggest_float("max_kl", 0.005, 0.1, log=True),
            "log_std_init": trial.suggest_float("log_std_init", -1.5, 0.0),
            "one_minus_gae_lambda": trial.suggest_float("one_minus_gae_lambda", 0.01, 0.2, log=True),
            "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.001, 0.05, log=True),
        }
    )


def convert_maml_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """A trial's sampled values as MAML keyword arguments (rl_zoo3's converter table, used again when a
    study's best trial is re-run)."""
    from torch import nn

    return {
        "fast_lr": sampled["fast_lr"],
        "learn_fast_lr": bool(sampled.get("learn_fast_lr", False)),
        "max_kl": sampled["max_kl"],
        "gae_lambda": 1 - sampled["one_minus_gae_lambda"],
        "gamma": 1 - sampled["one_minus_gamma"],
        "policy_kwargs": {
            "net_arch": {"pi": [100, 100], "vf": []},
            "activation_fn": nn.ReLU,
            "log_std_init": sampled["log_std_init"],
        },
    }


def sample_promp_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl_zoo3's optuna sampler for ProMP (``-optimize``): the inner step, Adam's step size and epochs, the
    clip range, the inner KL penalty, the action noise and the advantages' bias-variance trade-off."""
    del n_actions, n_envs, additional_args
    return convert_promp_params(
        {
            "fast_lr": trial.suggest_float("fast_lr", 0.005, 0.3, log=True),
            "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
            "n_epochs": trial.suggest_categorical("n_epochs", [3, 5, 10]),
            "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
            "init_inner_kl_penalty": trial.suggest_float("init_inner_kl_penalty", 1e-4, 1e-1, log=True),
            "log_std_init": trial.suggest_float("log_std_init", -1.5, 0.0),
            "one_minus_gae_lambda": trial.suggest_float("one_minus_gae_lambda", 0.01, 0.2, log=True),
        }
    )


def convert_promp_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """A trial's sampled values as ProMP keyword arguments (rl_zoo3's converter table)."""
    from torch import nn

    return {
        "fast_lr": sampled["fast_lr"],
        "learning_rate": sampled["learning_rate"],
        "n_epochs": int(sampled["n_epochs"]),
        "clip_range": sampled["clip_range"],
        "init_inner_kl_penalty": sampled["init_inner_kl_penalty"],
        "gae_lambda": 1 - sampled["one_minus_gae_lambda"],
        "policy_kwargs": {
            "net_arch": {"pi": [100, 100], "vf": []},
            "activation_fn": nn.ReLU,
            "log_std_init": sampled["log_std_init"],
        },
    }


def sample_pearl_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl_zoo3's optuna sampler for PEARL (``-optimize``): the latent's size, the KL weight, the reward
    scale (SAC's exploration against reward), the step size and the networks' width."""
    del n_actions, n_envs, additional_args
    return convert_pearl_params(
        {
            "latent_dim": trial.suggest_categorical("latent_dim", [2, 5, 8]),
            "kl_lambda": trial.suggest_float("kl_lambda", 0.01, 1.0, log=True),
            "reward_scale": trial.suggest_float("reward_scale", 1.0, 10.0, log=True),
            "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-3, log=True),
            "width": trial.suggest_categorical("width", [64, 128, 256]),
        }
    )


def convert_pearl_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """A trial's sampled values as PEARL keyword arguments (rl_zoo3's converter table)."""
    width = int(sampled["width"])
    return {
        "latent_dim": int(sampled["latent_dim"]),
        "kl_lambda": sampled["kl_lambda"],
        "reward_scale": sampled["reward_scale"],
        "learning_rate": sampled["learning_rate"],
        "policy_kwargs": {"net_arch": [width, width], "encoder_arch": [width, width]},
    }


def strip_for_acting(algo: str, src: str, dst: str) -> None:
    """Save a copy of an rl_zoo3 checkpoint that acts exactly as ``src`` and weighs little. For an
    off-policy algorithm (TD3, SAC, ...) the critics and target networks are zeroed and the optimizers'
    moments dropped, so they compress to almost nothing (TD3's 2x256 actor and critics: 4.9 MB to under
    0.5 MB). The actor is untouched, so ``predict`` and ``enjoy`` are unchanged, but the copy is for acting
    only: zeroed layers get zero gradients, so training cannot go on from it (``make reproduce`` keeps the
    full checkpoint under logs/). Checkpoints without a critic network (PPO, MAML) keep all their weights;
    the on-policy ones lose their optimizer's moments, which only training reads. SB3 writes zips
    uncompressed; the copy is deflated (SB3 reads both)."""
    import tempfile
    import zipfile
    from pathlib import Path

    import torch as th
    from rl_zoo3.utils import ALGOS
    from stable_baselines3.common.policies import BaseModel

    register_maml()
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; rl_zoo3 knows {sorted(ALGOS)}")
    model = ALGOS[algo].load(src, device="cpu")
    if algo in ON_POLICY:  # Adam's moments are twice the weights (RecurrentPPO's LSTMs: past 1 MB)
        model.policy.optimizer.state.clear()
    elif hasattr(model.policy, "critic"):
        with th.no_grad():
            for name in ("critic", "critic_target", "actor_target"):
                module = getattr(model.policy, name, None)
                for param in [] if module is None else module.parameters():
                    param.zero_()
        for net in (model.policy.actor, model.policy.critic):  # an off-policy policy's: each has an optimizer
            cast(BaseModel, net).optimizer.state.clear()
        encoder_optimizer = getattr(model.policy, "encoder_optimizer", None)  # PEARL's encoder is kept
        if encoder_optimizer is not None:
            encoder_optimizer.state.clear()
    with tempfile.TemporaryDirectory() as tmp:
        plain = Path(tmp) / "model.zip"
        model.save(plain)
        with zipfile.ZipFile(plain) as source, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as target:
            for item in source.infolist():
                target.writestr(item.filename, source.read(item.filename))


def _eval_env_gets_yaml_env_kwargs(manager_cls: type[ExperimentManager]) -> None:
    """Give rl_zoo3's evaluation env the YAML's ``env_kwargs`` (idempotent).

    rl_zoo3 2.9 copies the command line's ``--env-kwargs`` to the evaluation env when no
    ``--eval-env-kwargs`` is given, but ``env_kwargs`` read from the hyperparameter YAML replace the
    training env's dict only, so the evaluation env (``EvalCallback``, and ``-optimize``'s trial score)
    is built with the env's defaults. On CarmlNav that scores a policy trained with ``relative_goal`` on
    world-frame observations (TD3: 0-4 % success in evaluation while training episodes succeeded 65-77 %).
    """
    original = manager_cls._preprocess_hyperparams
    if getattr(original, "_carml_patched", False):
        return

    def preprocess(self: Any, *args: Any, **kwargs: Any) -> Any:
        result = original(self, *args, **kwargs)
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        return result

    preprocess._carml_patched = True  # type: ignore[attr-defined]
    manager_cls._preprocess_hyperparams = preprocess  # type: ignore[method-assign]  # the patch itself


def _continue_exactly(manager_cls: type[ExperimentManager]) -> None:
    """Make rl_zoo3's ``-i`` continue the checkpoint's run instead of starting a new one from its weights.

    rl_zoo3 loads a trained agent with the command line's seed and the YAML's hyperparameters, then trains
    ``n_timesteps`` more with ``num_timesteps`` reset: a new run that starts from the agent's weights
    (``maml_warm``'s warm start). To continue a run, the zip's own hyperparameters and generators are kept
    (no seed: MAML and ProMP zips carry Python's, numpy's, torch's and the env's) and it trains to the
    recipe's budget with ``reset_num_timesteps=False``, so the YAML's ``StopAfterMetaIterations`` and
    ``n_timesteps`` end it where the straight run ends. With a ``MetaCheckpointCallback`` zip (``--save-freq``
    here) the continued run equals the straight one (``tests/test_zoo_resume.py``).
    """
    from rl_zoo3.utils import ALGOS

    def load(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        del hyperparams  # the run's own, saved in its zip
        print(f"Continuing the run of {self.trained_agent}")
        return ALGOS[self.algo].load(
            self.trained_agent, env=env, tensorboard_log=self.tensorboard_log, verbose=self.verbose,
            device=self.device,
        )  # fmt: skip

    def learn(self: Any, model: Any) -> None:
        remaining = self.n_timesteps - model.num_timesteps
        if remaining <= 0:
            raise ValueError(
                f"{self.trained_agent} has stepped {model.num_timesteps} transitions, the recipe's whole "
                f"budget of {self.n_timesteps}: nothing left to continue"
            )
        kwargs: dict[str, Any] = {"callback": self.callbacks} if self.callbacks else {}
        if self.log_interval != -1:  # rl_zoo3's convention: -1 the default, below -1 no logging
            kwargs["log_interval"] = self.log_interval if self.log_interval > -1 else None
        with contextlib.suppress(KeyboardInterrupt):  # as rl_zoo3: the model is saved on an interrupt
            model.learn(remaining, reset_num_timesteps=False, **kwargs)

    manager_cls._load_pretrained_agent = load  # type: ignore[method-assign]
    manager_cls.learn = learn  # type: ignore[assignment,method-assign]


def _resume_argument(zoo_args: list[str]) -> list[str]:
    """``--resume CKPT`` as rl_zoo3's ``-i CKPT``, checked; the arguments without it otherwise unchanged."""
    i = zoo_args.index("--resume")
    if i + 1 >= len(zoo_args) or not zoo_args[i + 1].endswith(".zip"):
        raise ValueError(
            "--resume needs a checkpoint zip: --resume logs/<exp>/<algo>/<env>_<n>/rl_model_N_steps.zip"
        )
    if {"-i", "--trained-agent"} & set(zoo_args):
        raise ValueError(
            "--resume continues a run; -i/--trained-agent starts a new one from an agent: give one"
        )
    return [*zoo_args[:i], *zoo_args[i + 2 :], "-i", zoo_args[i + 1]]


def _rank_zero_writes_the_run(zoo_args: list[str]) -> list[str]:
    """Under torchrun (``make reproduce RANKS=2``), the arguments of this rank: rank 0's unchanged; every
    other rank gets a private log folder, removed at exit, and no TensorBoard.

    Each rank runs rl_zoo3's whole script, which numbers the run's folder (``<env>_<n>``) from what it finds
    on disk and writes ``config.yml``, ``args.yml`` and the monitor files there. Sharing the folder, a
    second rank would overwrite rank 0's monitor files or, started a moment later, number a stray empty
    ``<env>_<n+1>`` that ``make ship`` takes as the latest run. MAML and ProMP already save, log and run
    callbacks on rank 0 alone (docs/guide/data_parallel.md), so nothing of the run is lost.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and {"-optimize", "--optimize", "--optimize-hyperparameters"} & set(zoo_args):
        raise ValueError("-optimize runs one process per trial: launch it without torchrun (RANKS=1)")
    algo = zoo_args[zoo_args.index("--algo") + 1] if "--algo" in zoo_args[:-1] else None
    if world > 1 and algo not in zoo_algorithms():
        raise ValueError(
            f"under torchrun only {', '.join(zoo_algorithms())} train data-parallel; --algo {algo} would "
            f"train {world} independent copies: launch it without torchrun (RANKS=1)"
        )
    rank = int(os.environ.get("RANK", "0"))
    if rank == 0:
        return zoo_args
    folder = tempfile.mkdtemp(prefix=f"carml_zoo_rank{rank}_")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return [*zoo_args, "--log-folder", folder, "--tensorboard-log", ""]  # argparse: the last one wins


def main(argv: Sequence[str] | None = None) -> None:
    """Register MAML, then run rl_zoo3's ``train`` or ``enjoy`` on the remaining arguments (``train`` also
    takes ``--resume CKPT``: continue that checkpoint's run to the recipe's budget; under torchrun, MAML
    and ProMP train data-parallel and rank 0 alone writes the run)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in SCRIPTS:
        got = args[0] if args else "nothing"
        raise ValueError(
            f"usage: python -m carml_tools.zoo {{{'|'.join(SCRIPTS)}}} [rl_zoo3 flags]; got {got!r}"
        )
    script, zoo_args = args[0], args[1:]
    if script == "algorithms":
        print(" ".join(zoo_algorithms()))
        return
    register_maml()
    import rl_zoo3.exp_manager
    from rl_zoo3.enjoy import enjoy
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.train import train

    from sb3_maml import MetaCheckpointCallback

    if script == "train":
        ExperimentManager.default_vec_env_cls = staticmethod(auto_vec_env)  # type: ignore[assignment]
        _eval_env_gets_yaml_env_kwargs(ExperimentManager)
        rl_zoo3.exp_manager.CheckpointCallback = MetaCheckpointCallback  # type: ignore[misc]  # --save-freq
        if "--resume" in zoo_args:
            zoo_args = _resume_argument(zoo_args)
            _continue_exactly(ExperimentManager)
        zoo_args = _rank_zero_writes_the_run(zoo_args)
    sys.argv = [f"carml_tools.zoo {script}", *zoo_args]
    {"train": train, "enjoy": enjoy}[script]()


if __name__ == "__main__":
    main()
