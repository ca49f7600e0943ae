"""Env step throughput: CarmlNavVecEnv at 20 and 400 envs, a single gym.make env, and a naive shapely LIDAR.

The hidden-task families (``CarmlNavHiddenGoal-v0``, ``CarmlNavDynamics-v0``, their oracles with
``observe_task``) are timed at 400 envs beside ``CarmlNav-v0``, each as a ratio to it (target >= 0.9).
Usage: ``python benchmarks/env_speed.py [--seconds 2]``. One thread (OMP_NUM_THREADS=1 is set before
numpy loads). A full step is vehicle + LIDAR + collision + reward + observation (+ SB3 info dicts and
auto-resets for the vector env). Targets on the 2-core dev machine: >= 15,000 steps/s for
CarmlNavVecEnv(400) and >= 3,000 steps/s for the single env.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402
from shapely.geometry import LineString, Point, box  # noqa: E402

import carml_envs  # noqa: E402, F401  (registers CarmlNav-v0)
from carml_envs import CarmlNavVecEnv, NavConfig  # noqa: E402
from carml_envs.lidar import beam_offsets  # noqa: E402


def _timed(step, seconds: float) -> tuple[int, float]:
    """Call ``step()`` (returning the number of env steps it made) for at least ``seconds``."""
    count, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        count += step()
    return count, elapsed


def vec_steps_per_s(n_envs: int, seconds: float, fixed_tasks: bool) -> float:
    """MAML-style: n_envs / 20 episodes per task on 20 tasks (or a fresh task per episode)."""
    vec = CarmlNavVecEnv(n_envs)
    vec.seed(0)
    vec.reset()
    if fixed_tasks:
        tasks = vec.sample_tasks(20)
        for i in range(n_envs):
            vec.env_method("reset_task", tasks[i * 20 // n_envs], indices=[i])
    vec.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (64, n_envs, 2)).astype(np.float32)
    k = [0]

    def step() -> int:
        vec.step(actions[k[0] % 64])
        k[0] += 1
        return n_envs

    count, elapsed = _timed(step, seconds)
    return count / elapsed


def _fixed_task_stepper(n_envs: int, **kwargs: object):
    """A warmed-up CarmlNavVecEnv on 20 fixed tasks and a function timing ``k`` of its steps (steps/s)."""
    vec = CarmlNavVecEnv(n_envs, **kwargs)
    vec.seed(0)
    vec.reset()
    tasks = vec.sample_tasks(20)
    for i in range(n_envs):
        vec.env_method("reset_task", tasks[i * 20 // n_envs], indices=[i])
    vec.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (64, n_envs, 2)).astype(np.float32)
    done = [0]

    def timed(k: int) -> float:
        start = time.perf_counter()
        for _ in range(k):
            vec.step(actions[done[0] % 64])
            done[0] += 1
        return k * n_envs / (time.perf_counter() - start)

    timed(20)
    return timed


def single_steps_per_s(seconds: float) -> float:
    """gym.make env (with its TimeLimit / order / checker wrappers), a fresh task per episode."""
    env = gym.make("CarmlNav-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(256)]
    k = [0]

    def step() -> int:
        _, _, terminated, truncated, _ = env.step(actions[k[0] % 256])
        k[0] += 1
        if terminated or truncated:
            env.reset()
        return 1

    count, elapsed = _timed(step, seconds)
    return count / elapsed


def shapely_scans_per_s(seconds: float) -> float:
    """Naive LIDAR: per beam a LineString intersected with the union of obstacle and wall boundaries."""
    cfg = NavConfig()
    env = gym.make("CarmlNav-v0")
    env.reset(seed=0)
    tasks = env.unwrapped.sample_tasks(20)
    offsets = beam_offsets(cfg.lidar_beams, cfg.lidar_fov)
    walls = box(0, 0, cfg.arena_size, cfg.arena_size).boundary
    k = [0]

    def scan() -> int:
        task = tasks[k[0] % 20]
        k[0] += 1
        x, y, theta = task.start
        boundary = shapely.union_all([p.boundary for p in task.obstacles] + [walls])
        reach = cfg.lidar_range
        ends = [(x + reach * math.cos(theta + b), y + reach * math.sin(theta + b)) for b in offsets]
        hits = [LineString([(x, y), end]).intersection(boundary) for end in ends]
        origin = Point(x, y)
        [reach if h.is_empty else min(reach, h.distance(origin)) for h in hits]
        return 1

    count, elapsed = _timed(scan, seconds)
    return count / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per figure")
    args = parser.parse_args()
    print(f"threads: OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']} (numpy {np.__version__}, one process)")
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores")
    rows = [
        ("CarmlNavVecEnv(20), 20 fixed tasks", vec_steps_per_s(20, args.seconds, True)),
        ("CarmlNavVecEnv(400), 20 tasks x 20 envs", vec_steps_per_s(400, args.seconds, True)),
        ("CarmlNavVecEnv(400), fresh task per episode", vec_steps_per_s(400, args.seconds, False)),
        ("gym.make('CarmlNav-v0') single env", single_steps_per_s(args.seconds)),
        ("naive shapely LIDAR scans (LIDAR only)", shapely_scans_per_s(args.seconds)),
    ]
    for name, rate in rows:
        print(f"{name:<48s} {rate:>12,.0f} steps/s")
    # The families against CarmlNav-v0: the same 20 task seeds, the same actions, 400 envs; each
    # variant warmed up, then timed over 200 steps, 5 rounds interleaved (A B C A B C ...) so that drift
    # hits all alike; the median round.
    variants = {"CarmlNav-v0": {}}
    for env_id, kwargs in carml_envs.FAMILIES.items():
        if kwargs:
            variants[env_id] = kwargs
            variants[f"{env_id}, observe_task"] = {**kwargs, "observe_task": True}
    stepper = {name: _fixed_task_stepper(400, **kwargs) for name, kwargs in variants.items()}
    rates: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(5):
        for name, step in stepper.items():
            rates[name].append(step(200))
    base = float(np.median(rates["CarmlNav-v0"]))
    for name, values in rates.items():
        rate = float(np.median(values))
        print(f"{'CarmlNavVecEnv(400) ' + name:<62s} {rate:>10,.0f} steps/s  {rate / base:.2f}x")
    print(f"load average after:  {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
