"""The randomness of a meta-iteration as a function of (seed, iteration, phase, task, episode) only.

Training draws nothing from a generator whose state depends on how the work is laid out: the tasks
come from a generator keyed by (seed, iteration); in each sampling phase (inner step k, then
validation) episode j of the meta-batch (task m, episode b: j = m * n_episodes + b) gets the env seed
``env_seed + j`` and its own torch generator for its action noise; the curvature subsample's draw is
keyed per task. So the same seed gives the same run however the tasks are split across ranks, VecEnv
slots or rounds (world-size invariance), and a run resumed at iteration k draws what it would have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th

_TASKS, _CURVATURE, _VALUE = 0, 1, 2  # stream ids beside the sampling phases (3 + phase)
# Env seeds: job j of phase p of iteration i gets root + (i << 32) + (p << 24) + j, with root < 2**62 drawn
# from the run's seed: no two (iteration, phase, job) of a run share one, and all stay below 2**63.
PHASE_BITS, JOB_BITS = 8, 24


def _words(*key: int, n: int = 1) -> np.ndarray:
    return np.random.SeedSequence([int(k) for k in key]).generate_state(n, dtype=np.uint64)


@dataclass(frozen=True)
class PhaseSeeds:
    """One sampling phase's seeds for the jobs ``first_job, first_job + 1, ...`` of the meta-batch's
    episodes (a rank's block): ``env_seed + j`` seeds job j's env, ``noise_generators`` its action
    noise."""

    env_seed: int
    noise_key: tuple[int, ...]
    first_job: int

    def noise_generators(self, first: int, n: int) -> list[th.Generator]:
        """The CPU generators of the action noise of local jobs ``first .. first + n - 1`` (global jobs
        from first_job + first): word j of one seed sequence seeds global job j, whatever the split."""
        start = self.first_job + first
        words = _words(*self.noise_key, n=start + n)[start:] >> np.uint64(1)
        return [th.Generator().manual_seed(int(w)) for w in words]


@dataclass(frozen=True)
class IterationSeeds:
    """The seeds of meta-iteration ``iteration`` of a run seeded ``seed``."""

    seed: int
    iteration: int

    def task_generator(self) -> np.random.Generator:
        """The generator the iteration's tasks are drawn with."""
        return np.random.Generator(np.random.PCG64(_words(self.seed, self.iteration, _TASKS, n=4)))

    def value_generator(self) -> th.Generator:
        """The CPU generator that shuffles the value net's minibatches."""
        return th.Generator().manual_seed(int(_words(self.seed, self.iteration, _VALUE)[0] >> np.uint64(1)))

    def phase(self, phase: int, first_task: int, n_episodes: int) -> PhaseSeeds:
        """The seeds of sampling phase ``phase`` for the tasks from ``first_task`` on."""
        if not 0 <= phase < 2**PHASE_BITS:
            raise ValueError(
                f"at most {2**PHASE_BITS - 1} inner steps have their own seeds, got phase {phase}"
            )
        root = int(_words(self.seed)[0] >> np.uint64(2))
        env_seed = root + (self.iteration << (PHASE_BITS + JOB_BITS)) + (phase << JOB_BITS)
        return PhaseSeeds(env_seed, (self.seed, self.iteration, 3 + phase, 1), first_task * n_episodes)

    def curvature_keys(self, phase: int, tasks: range, n_episodes: int) -> th.Tensor:
        """Uniform keys [len(tasks), n_episodes] that choose each task's curvature episodes in phase
        ``phase`` (``Batch.subsample_episodes``), one generator per task."""
        rows = []
        for task in tasks:
            seed = int(_words(self.seed, self.iteration, _CURVATURE, phase, task)[0] >> np.uint64(1))
            rows.append(th.rand(n_episodes, generator=th.Generator().manual_seed(seed)))
        return th.stack(rows)
