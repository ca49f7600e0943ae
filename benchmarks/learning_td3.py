"""Learning benchmark: does stock SB3 TD3 learn to reach goals on CarmlNav-v0 with given env kwargs?

Trains SB3's unmodified ``TD3`` (actor and critics 2x256 ReLU, as in the paper) on a single
``gym.make("CarmlNav-v0", **env_kwargs)`` env (a fresh training task every episode), then evaluates
the deterministic policy on held-out test tasks (``env.unwrapped.sample_tasks(n, split="test")``,
one episode each through ``reset(options={"task": t})``) and prints the success, collision and
timeout rates, the mean return, the training wall time and the thread setting.

Usage::

    python benchmarks/learning_td3.py --steps 40000 --seed 0 --env-kwargs normalize_obs=True
    python benchmarks/learning_td3.py --env-kwargs '{"reward": "r2", "fixed_start": true}'

``--env-kwargs`` takes JSON or ``key=value`` pairs (values parsed as JSON where they can be, so
``normalize_obs=true``/``True``, ``goal_bonus=100``; otherwise kept as strings, so ``reward=r1``).
One thread (OMP_NUM_THREADS=1 and ``torch.set_num_threads``) unless ``--threads`` says otherwise.
During training, every ``--log-every`` steps it prints the outcome rates of the last 100 training
episodes (with exploration noise), so a run shows when it starts to reach goals.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import TD3  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.noise import NormalActionNoise  # noqa: E402

import carml_envs  # noqa: E402, F401  (registers CarmlNav-v0)


def parse_env_kwargs(items: list[str]) -> dict:
    """``['{"a": 1}']`` or ``['a=1', 'b=r1']`` -> dict (JSON values where they parse)."""
    kwargs: dict = {}
    for item in items:
        item = item.strip()
        if not item:
            continue
        if item.startswith("{"):
            kwargs.update(json.loads(item))
            continue
        for pair in item.split(","):
            if "=" not in pair:
                raise SystemExit(f"--env-kwargs: expected key=value or JSON, got {pair!r}")
            key, value = (s.strip() for s in pair.split("=", 1))
            literal = {"True": "true", "False": "false", "None": "null"}.get(value, value)
            try:
                kwargs[key] = json.loads(literal)
            except json.JSONDecodeError:
                kwargs[key] = value
    return kwargs


def outcome(info: dict, truncated: bool) -> str:
    if info.get("collision"):
        return "collision"
    if info.get("is_success"):
        return "success"
    return "timeout" if truncated else "other"


class OutcomeLogger(BaseCallback):
    """Print the outcome rates and mean return of the last 100 training episodes every ``every`` steps."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every
        self.outcomes: collections.deque = collections.deque(maxlen=100)
        self.returns: collections.deque = collections.deque(maxlen=100)
        self.ep_return = 0.0
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        self.ep_return += float(self.locals["rewards"][0])
        if self.locals["dones"][0]:
            info = self.locals["infos"][0]
            self.outcomes.append(outcome(info, info.get("TimeLimit.truncated", False)))
            self.returns.append(self.ep_return)
            self.ep_return = 0.0
        if self.every and self.num_timesteps % self.every == 0 and self.outcomes:
            n = len(self.outcomes)
            rates = {k: sum(o == k for o in self.outcomes) / n for k in ("success", "collision", "timeout")}
            print(
                f"  step {self.num_timesteps:>7d}  {time.perf_counter() - self.start:6.0f} s  "
                f"last {n:3d} train episodes: success {rates['success']:.0%}  "
                f"collision {rates['collision']:.0%}  timeout {rates['timeout']:.0%}  "
                f"return {np.mean(self.returns):8.2f}",
                flush=True,
            )
        return True


def evaluate(model: TD3, env_kwargs: dict, n_episodes: int, seed: int) -> dict:
    """One deterministic episode on each of ``n_episodes`` held-out test tasks."""
    env = gym.make("CarmlNav-v0", **env_kwargs)
    env.reset(seed=seed)
    tasks = env.unwrapped.sample_tasks(n_episodes, split="test")
    counts = collections.Counter()
    returns, lengths = [], []
    for task in tasks:
        obs, _ = env.reset(options={"task": task})
        total, steps, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            steps += 1
            done = terminated or truncated
        counts[outcome(info, truncated)] += 1
        returns.append(total)
        lengths.append(steps)
    env.close()
    return {
        "episodes": n_episodes,
        **{k: counts[k] / n_episodes for k in ("success", "collision", "timeout")},
        "mean_return": float(np.mean(returns)),
        "mean_length": float(np.mean(lengths)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=40_000, help="training env steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env-kwargs", nargs="*", default=[], help="JSON or key=value pairs")
    parser.add_argument(
        "--eval-episodes", type=int, default=100, help="held-out test tasks, one episode each"
    )
    parser.add_argument("--learning-starts", type=int, default=5_000, help="random warm-up steps")
    parser.add_argument("--buffer-size", type=int, default=1_000_000)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--learning-rate", type=float, default=3e-4)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--noise-std", type=float, default=0.1, help="Gaussian exploration noise")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--log-every", type=int, default=5_000, help="print training outcomes (0: never)")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    env = gym.make("CarmlNav-v0", **env_kwargs)
    config = env.unwrapped.config
    print(
        f"env_kwargs={env_kwargs}  reward={config.reward} {config.reward_params}  "
        f"normalize_obs={config.normalize_obs}"
    )
    print(
        f"TD3 net_arch={args.net_arch} steps={args.steps} learning_starts={args.learning_starts} "
        f"buffer={args.buffer_size} batch={args.batch_size} lr={args.learning_rate} gamma={args.gamma} "
        f"noise_std={args.noise_std} seed={args.seed}"
    )
    print(f"threads: torch={torch.get_num_threads()} OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    n_actions = env.action_space.shape[0]
    model = TD3(
        "MlpPolicy",
        env,
        learning_rate=args.learning_rate,
        buffer_size=args.buffer_size,
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        gamma=args.gamma,
        action_noise=NormalActionNoise(np.zeros(n_actions), args.noise_std * np.ones(n_actions)),
        policy_kwargs={"net_arch": args.net_arch},
        seed=args.seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(args.steps, callback=OutcomeLogger(args.log_every))
    train_s = time.perf_counter() - start
    start = time.perf_counter()
    result = evaluate(model, env_kwargs, args.eval_episodes, seed=10_000 + args.seed)
    eval_s = time.perf_counter() - start
    print(f"train: {args.steps} steps in {train_s:.0f} s ({args.steps / train_s:.0f} steps/s)")
    print(
        f"test ({result['episodes']} held-out tasks, deterministic): success {result['success']:.0%}  "
        f"collision {result['collision']:.0%}  timeout {result['timeout']:.0%}  "
        f"mean return {result['mean_return']:.2f}  mean length {result['mean_length']:.0f}  "
        f"(eval {eval_s:.0f} s)"
    )
    print(
        "RESULT "
        + json.dumps(
            {
                "env_kwargs": env_kwargs,
                "steps": args.steps,
                "seed": args.seed,
                "train_s": round(train_s, 1),
                **result,
            }
        )
    )


if __name__ == "__main__":
    main()
