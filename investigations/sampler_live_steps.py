"""What stepping only the running episodes saves: one meta-batch sampled both ways with the same policy.

The sampler steps only the slots whose episode still runs when the VecEnv's class offers
``step_subset`` (``CarmlNavVecEnv``); under a wrapper, which hides it, every slot is stepped until the
round's longest episode ends. Both give the same episodes. For each way this prints the real transitions
(the episodes' steps, what ``num_timesteps`` counts), the env rows actually stepped, and the seconds of
the sampling (one torch thread; median of ``--repeats``).

Usage: ``python investigations/sampler_live_steps.py
[--model trained_agents/maml/CarmlNav-v0_1/CarmlNav-v0.zip] [--tasks 20 --episodes 20 --repeats 3]``
(the model's own env settings are used).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch as th
from stable_baselines3.common.vec_env import VecMonitor

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--model", default=str(ROOT / "trained_agents/maml/CarmlNav-v0_1/CarmlNav-v0.zip"))
    parser.add_argument("--tasks", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    th.set_num_threads(1)

    import carml_envs
    from carml_tools.evaluate import saved_env_kwargs
    from sb3_maml import MAML
    from sb3_maml.common.sampler import TaskSampler

    env_kwargs = saved_env_kwargs(args.model)
    model = MAML.load(args.model, device="cpu")
    for wrapped in (False, True):
        venv = carml_envs.CarmlNavVecEnv(args.tasks * args.episodes, **env_kwargs)
        env = VecMonitor(venv) if wrapped else venv
        venv.seed(0)
        venv.reset()
        tasks = venv.sample_tasks(args.tasks)
        stepped: list[int] = []
        original = venv._batch.step

        def step(action, rows=None, original=original, venv=venv, stepped=stepped):
            stepped.append(venv.num_envs if rows is None else len(rows))
            return original(action, rows)

        venv._batch.step = step
        seconds, counted = [], []
        for _ in range(args.repeats):
            stepped.clear()
            real: list[int] = []
            th.manual_seed(0)
            sampler = TaskSampler(env, model.policy)
            start = time.perf_counter()
            params = model.policy.get_flat_actor_params()
            episodes = sampler.sample(tasks, params, args.episodes, lambda n, _, real=real: real.append(n))
            seconds.append(time.perf_counter() - start)
            counted.append(sum(real))
        way = "whole (wrapped)" if wrapped else "running only"
        print(
            f"{way:16s}: {counted[-1]} real transitions, {sum(stepped)} env rows stepped, "
            f"longest episode {int(episodes.lengths.max())} of mean {episodes.lengths.mean():.0f} steps, "
            f"{statistics.median(seconds):.2f} s per meta-batch (median of {args.repeats})"
        )


if __name__ == "__main__":
    main()
