"""The vector-env contract's check, shared by the env tests: a `CarmlNavVecEnv` stepped beside single envs
with the same seeds, tasks and actions gives the same transitions (SB3's auto-reset included)."""

from __future__ import annotations

import numpy as np

from carml_envs import CarmlNavEnv, CarmlNavVecEnv


def seeded_alike(n: int, seed: int, **kwargs: object) -> tuple[CarmlNavVecEnv, list[CarmlNavEnv]]:
    """A `CarmlNavVecEnv` of ``n`` envs seeded with ``seed`` and reset, and ``n`` single envs reset with
    the seeds SB3 gives its sub-envs (``seed + i``)."""
    vec = CarmlNavVecEnv(n, **kwargs)
    singles = [CarmlNavEnv(**kwargs) for _ in range(n)]
    vec.seed(seed)
    vec.reset()
    for i, env in enumerate(singles):
        env.reset(seed=seed + i)
    return vec, singles


def step_alongside(vec, singles, n_steps: int, rng: np.random.Generator) -> int:
    """Step ``vec`` and ``singles`` (already reset alike) with the same random actions for ``n_steps``,
    asserting equal rewards, dones, observations and terminal observations; the episodes that ended."""
    n, ended = len(singles), 0
    for _ in range(n_steps):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, terminated, truncated, _ = env.step(actions[i])
            assert rewards[i] == np.float32(r) and dones[i] == (terminated or truncated)
            if terminated or truncated:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                ended += 1
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[i], o)
    return ended
