"""Saving and loading a meta-learner: SB3's zip, written atomically, with the generators' state in its
data (so a resumed run continues exactly), across baselines and step-size settings, with errors that name
the file, and ``load_untrusted``, which unpickles nothing."""

from __future__ import annotations

import io
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv

from sb3_maml.common.distributed import Ranks
from sb3_maml.common.seeding import SeedingMixin
from sb3_maml.common.value_baseline import ValueBaseline
from sb3_maml.common.zip_checks import (
    atomic_write,
    check_checkpoint,
    literal_policy_kwargs,
    read_checkpoint_data,
)

SelfAlgorithm = TypeVar("SelfAlgorithm", bound="CheckpointMixin")


class CheckpointMixin(SeedingMixin):
    """SB3's save and load with the generators' state in the zip's data (a resumed run continues exactly),
    an atomic write (an interrupted save keeps the previous checkpoint) and errors that name the file: what
    every algorithm of this package saves with."""

    # The constructor argument behind SB3's ``learning_rate`` (a plain float replaces a schedule in
    # ``load_untrusted``).
    SCHEDULED_ARG: ClassVar[str] = "learning_rate"
    # Plain values that replace pickled fields in ``load_untrusted`` where None would not do.
    UNTRUSTED_DEFAULTS: ClassVar[dict[str, Any]] = {}

    def save(
        self,
        path: str | Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """SB3's zip save, atomic for paths: written beside the target, then renamed over it, so an
        interrupted save (a full disk, a killed process) never destroys the previous checkpoint. In a
        data-parallel run only rank 0 writes (all ranks hold the same model); the others return."""
        if not self._writes_checkpoints():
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
        atomic_write(target, lambda f: super(CheckpointMixin, self).save(f, exclude, include))

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfAlgorithm], path: str | Path | io.BufferedIOBase, *args: Any, **kwargs: Any
    ) -> SelfAlgorithm:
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
        cls: type[SelfAlgorithm],
        path: str | Path,
        env: GymEnv,
        policy_kwargs: dict[str, Any] | None = None,
        device: th.device | str = "auto",
        **kwargs: Any,
    ) -> SelfAlgorithm:
        """Load a zip from someone you do not trust without unpickling anything: an SB3 zip stores
        some fields as pickles, and unpickling runs whatever code the pickle names. Every pickled field
        is replaced (SB3's ``custom_objects``): the policy class by the algorithm's ``MlpPolicy``, the
        spaces by ``env``'s, ``policy_kwargs`` by the given ones or a rebuild from the zip's readable text
        (Python literals and the activations of ``torch.nn``), the learning-rate schedule by the zip's
        plain step size (``SCHEDULED_ARG``: MAML's ``fast_lr``), and the rest (last observations, episode
        buffers, saved generators, PEARL's training tasks) by None. Weights are read with
        ``torch.load(weights_only=True)``. A zip whose step size is a schedule needs it as a float among
        ``kwargs``.
        """
        fields = read_checkpoint_data(path)
        custom: dict[str, Any] = {}
        for key, value in fields.items():
            if isinstance(value, dict) and ":serialized:" in value:
                custom[key] = cls.UNTRUSTED_DEFAULTS.get(key)
        vec_env = cls._wrap_env(env) if not isinstance(env, VecEnv) else env
        custom.update(
            policy_class=cls.policy_aliases["MlpPolicy"],
            observation_space=vec_env.observation_space,
            action_space=vec_env.action_space,
            policy_kwargs=literal_policy_kwargs(fields.get("policy_kwargs"))
            if policy_kwargs is None
            else policy_kwargs,
        )
        arg = cls.SCHEDULED_ARG
        for name in {arg, "learning_rate"}:
            if name in custom and arg not in kwargs:
                raise ValueError(
                    f"{path}: {arg} is a schedule, which cannot be loaded without unpickling; pass {arg}="
                )
        if arg in kwargs:
            custom["learning_rate"] = kwargs[arg]
        custom.update(kwargs)
        return cls.load(path, env=vec_env, device=device, custom_objects=custom, **kwargs)

    def _writes_checkpoints(self) -> bool:
        """Whether this process writes the zip (every rank but rank 0 of a data-parallel run does not)."""
        return True


class SavingMixin(CheckpointMixin):
    """SB3's save and load for MAML-style algorithms: the value baseline's and the step sizes' Adam
    state travel with the policy, the generators with the data, and rank 0 alone writes."""

    SCHEDULED_ARG: ClassVar[str] = "fast_lr"

    _ranks: Ranks
    value_baseline: ValueBaseline | None
    fast_lr_optimizer: th.optim.Adam | None
    vf_learning_rate: float
    fast_lr_learning_rate: float

    def _writes_checkpoints(self) -> bool:
        return self._ranks.is_main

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
                f"{type(self).__name__}: the zip's per-parameter step sizes (learn_fast_lr=True) are "
                "dropped: this model adapts with fast_lr; load with learn_fast_lr=True to keep them",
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

    def _excluded_save_params(self) -> list[str]:
        excluded: tuple[str, ...] = (
            "_sampler",
            "_seed_reset_pending",
            "value_baseline",
            "derivatives",
            "_ranks",
            "_adapted",  # made again from adapt by _setup_model
        )
        excluded += ("_warned_task_generator",)
        return [*super()._excluded_save_params(), *excluded]
