"""Seeding a meta-learner and carrying its generators through a checkpoint: Python's, numpy's, torch's
and the env's sub-envs' generators are captured at save and put back once when a loaded model learns, so
that a resumed run continues exactly as the saved one would have; a seed given after loading wins."""

from __future__ import annotations

import contextlib
import random
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv


class SeedingMixin(BaseAlgorithm):
    """The generators' state of a model (``_rng_state``: a loaded model's, still to be restored) and the
    env reset that a seed waits for (``_seed_reset_pending``)."""

    _rng_state: dict[str, Any] | None
    _seed_reset_pending: VecEnv | None
    _episode_seed: int | None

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
        env: VecEnv | None = getattr(self, "_seed_reset_pending", None)
        self._seed_reset_pending = None
        if env is not None and env is self.env:
            env.reset()
