"""The dynamics oracle fed an estimate of the car, not the truth: ``CarmlNavDynamics-v0``'s reference rows.

Two rows bound what identifying the car is worth, beside the rows that adapt (PEARL, MAML, RL²):

- the oracle fed the nominal car (0, 1, 1) at every step: its driving without the task (a task-blind
  policy as good as the oracle is on the nominal car);
- identify-then-act in the manner of RMA (Kumar et al., "RMA: Rapid Motor Adaptation for Legged Robots",
  RSS 2021): an adaptation module regresses the car's hidden (steer offset, steer gain, speed gain) from
  the last ``history`` steps of its own motion and commands, trained by supervised learning on rollouts
  whose car is known, and the oracle acts on the module's estimate at every step (on the nominal car at an
  episode's first, before any motion is seen). As in RMA's second
  phase, the later rounds of data are driven by the oracle fed the module's own estimates (what it meets
  at test time), the first by the oracle fed the truth.

A step's features are what the bicycle model (``carml_envs.vehicle``) makes of the car: the chord driven
along and across the heading and the heading change, each over its nominal full-command size, and the
command itself; the module sees them for the last steps, most recent first, with a mask of the steps the
episode has had. ``python -m carml_tools.identify ORACLE.zip --out PATH`` trains one;
``python -m carml_tools.evaluate ORACLE.zip --feed-car nominal`` (or ``--feed-car PATH``) scores the rows.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

import carml_envs
from carml_envs.config import NavConfig
from carml_envs.vehicle import wrap_angle

FEATURES = 5  # forward chord, lateral chord, heading change, speed command, steering command
NOMINAL_CAR = np.array([0.0, 1.0, 1.0])  # (steer offset, steer gain, speed gain)
FORMAT = "carml_tools.identify.AdaptationModule/1"
Estimator = Callable[["History"], np.ndarray]


def check_oracle_config(config: NavConfig) -> None:
    """ValueError unless the observation is the dynamics oracle's: normalised, with the car appended last."""
    if not (config.random_dynamics and config.observe_task and config.normalize_obs):
        raise ValueError(
            "feeding the oracle a car needs CarmlNavDynamics-v0's oracle observation (random_dynamics, "
            f"observe_task and normalize_obs all True); got random_dynamics={config.random_dynamics}, "
            f"observe_task={config.observe_task}, normalize_obs={config.normalize_obs}"
        )


def step_features(config: NavConfig, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """``[N, FEATURES]``: each car's motion over one step, from normalised observations: the chord driven,
    along and across the heading at the step's start, over ``max_speed * dt``; the heading change over the
    nominal car's at a full left command; the command ``action``, clipped as the env clips it."""
    b = config.lidar_beams
    half_size = 0.5 * config.arena_size  # normalize_obs maps x, y in [0, size] to [-1, 1], theta by 1/pi
    dx = (next_obs[:, b] - obs[:, b]) * half_size
    dy = (next_obs[:, b + 1] - obs[:, b + 1]) * half_size
    theta = obs[:, b + 2] * np.pi
    turn = wrap_angle((next_obs[:, b + 2] - obs[:, b + 2]) * np.pi)
    reach = config.max_speed * config.dt
    full_turn = reach * math.tan(config.max_steer) / config.wheelbase
    cos, sin = np.cos(theta), np.sin(theta)
    return np.stack(
        [
            (dx * cos + dy * sin) / reach,
            (dy * cos - dx * sin) / reach,
            turn / full_turn,
            *np.clip(action, -1.0, 1.0).T,
        ],
        axis=1,
    )


class History:
    """The last ``length`` steps' features of ``n`` cars, most recent first, and which steps exist."""

    def __init__(self, n: int, length: int) -> None:
        if length < 1:
            raise ValueError(f"history length must be >= 1, got {length}")
        self.features = np.zeros((n, length, FEATURES))
        self.mask = np.zeros((n, length))

    def push(self, features: np.ndarray) -> None:
        self.features[:, 1:] = self.features[:, :-1]
        self.mask[:, 1:] = self.mask[:, :-1]
        self.features[:, 0] = features
        self.mask[:, 0] = 1.0

    def reset(self, rows: np.ndarray) -> None:
        """Forget the steps of ``rows`` (a new episode)."""
        self.features[rows] = 0.0
        self.mask[rows] = 0.0

    def inputs(self) -> np.ndarray:
        """``[n, length * (FEATURES + 1)]``: the features (0 where no step exists) and the mask."""
        n = len(self.mask)
        return np.concatenate([self.features.reshape(n, -1), self.mask], axis=1)


class AdaptationModule(nn.Module):
    """RMA's adaptation module: an MLP from a ``History``'s inputs to the car (offset, gain, speed gain)."""

    def __init__(self, history: int, hidden: Sequence[int] = (128, 128)) -> None:
        super().__init__()
        if history < 1 or not hidden or any(h < 1 for h in hidden):
            raise ValueError(f"need history >= 1 and positive hidden sizes, got {history}, {list(hidden)}")
        self.history, self.hidden = int(history), [int(h) for h in hidden]
        sizes = [history * (FEATURES + 1), *self.hidden]
        layers: list[nn.Module] = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(fan_in, fan_out), nn.ReLU()]
        self.net = nn.Sequential(*layers, nn.Linear(sizes[-1], 3))

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        return self.net(inputs)

    def estimate(self, history: History) -> np.ndarray:
        """The estimated cars, ``[n, 3]`` (an ``Estimator``); the nominal car where no step is seen yet (the
        module is trained on histories of at least one step)."""
        with th.no_grad():
            cars = self.net(th.as_tensor(history.inputs(), dtype=th.float32)).double().numpy()
        cars[history.mask[:, 0] == 0] = NOMINAL_CAR
        return cars

    def save(self, path: str | Path) -> None:
        """Written beside and moved in, so a failed write keeps the old file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        state = {"format": FORMAT, "history": self.history, "hidden": self.hidden, "state": self.state_dict()}
        th.save(state, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> AdaptationModule:
        """A module saved by ``save``; ValueError naming the file if it is missing, truncated or foreign."""
        try:  # weights_only: a file's pickle may hold tensors and plain values only, never code
            state = th.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # missing, truncated, not a torch file, or pickled objects
            raise ValueError(f"{path}: not a readable adaptation module ({type(error).__name__})") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"{path}: not an adaptation module saved by carml_tools.identify")
        try:
            module = cls(state["history"], state["hidden"])
            module.load_state_dict(state["state"])
        except (KeyError, TypeError, RuntimeError) as error:  # a key missing, a tensor of another shape
            raise ValueError(
                f"{path}: a damaged adaptation module ({type(error).__name__}: {error})"
            ) from None
        return module.eval()


def nominal_car(history: History) -> np.ndarray:
    """The nominal car for every row, whatever the history (an ``Estimator``)."""
    return np.tile(NOMINAL_CAR, (len(history.mask), 1))


def fed_predictor(
    model: Any, config: NavConfig, estimator: Estimator, history: int, deterministic: bool = True
) -> Callable[[np.ndarray], np.ndarray]:
    """``carml_tools.evaluate``'s predictor for one rollout: the oracle ``model`` acting on observations
    whose car entries (the last three) are ``estimator``'s, from the steps seen so far. It keeps the last
    observation and action between calls, so it serves one rollout; only a sub-env's first episode is
    scored there, so its later episodes may carry the earlier one's steps."""
    check_oracle_config(config)
    memory: dict[str, Any] = {}

    def predict(obs: np.ndarray) -> np.ndarray:
        if "history" not in memory:
            memory["history"] = History(len(obs), history)
        else:
            memory["history"].push(step_features(config, memory["obs"], memory["action"], obs))
        fed = obs.copy()
        fed[:, -3:] = estimator(memory["history"])
        action = np.asarray(model.predict(fed, deterministic=deterministic)[0])
        memory["obs"], memory["action"] = obs, action
        return action

    return predict


def collect(
    model: Any,
    env_kwargs: dict[str, Any],
    tasks: Sequence[Any],
    n_steps: int,
    history: int,
    estimator: Estimator | None,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(inputs, cars): every step's ``History`` inputs and its true car, from ``n_steps`` steps of the
    oracle with sampled actions on each of ``tasks`` (a sub-env each, episodes restarting on the same task),
    fed the truth (``estimator`` None) or ``estimator``'s car. Steps with an empty history are left out."""
    venv = carml_envs.CarmlNavVecEnv(len(tasks), **env_kwargs)
    config = venv.config
    check_oracle_config(config)
    venv.seed(seed)
    for i, task in enumerate(tasks):
        venv.env_method("reset_task", task, indices=[i])
    truth = np.array([task.dynamics.as_array() for task in tasks])
    memory = History(len(tasks), history)
    inputs, cars = [], []
    obs = np.asarray(venv.reset())
    for _ in range(n_steps):
        fed = obs.copy()
        if estimator is not None:
            fed[:, -3:] = estimator(memory)
        action = np.asarray(model.predict(fed, deterministic=False)[0])
        next_obs, _, dones, infos = venv.step(action)
        next_obs = np.asarray(next_obs)
        last = np.array(
            [info.get("terminal_observation", o) for info, o in zip(infos, next_obs, strict=True)]
        )
        memory.push(step_features(config, obs, action, last))
        inputs.append(memory.inputs())
        cars.append(truth)
        memory.reset(np.flatnonzero(dones))
        obs = next_obs
    venv.close()
    return np.concatenate(inputs).astype(np.float32), np.concatenate(cars).astype(np.float32)


def fit(module: AdaptationModule, inputs: np.ndarray, cars: np.ndarray, epochs: int, seed: int) -> float:
    """Adam on the mean squared error of the car, minibatches of 512; returns the last epoch's loss."""
    gen = th.Generator().manual_seed(seed)
    x, y = th.as_tensor(inputs), th.as_tensor(cars)
    optimizer = th.optim.Adam(module.parameters(), lr=1e-3)
    mean = float("nan")
    for _ in range(epochs):
        total = 0.0
        for rows in th.randperm(len(x), generator=gen).split(512):
            loss = nn.functional.mse_loss(module(x[rows]), y[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(rows)
        mean = total / len(x)
    return mean


def train_adaptation_module(
    model: Any,
    env_kwargs: dict[str, Any],
    n_tasks: int = 200,
    n_steps: int = 300,
    history: int = 16,
    rounds: int = 3,
    epochs: int = 20,
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> AdaptationModule:
    """RMA's second phase on training tasks: round 0's rollouts feed the oracle the truth, round r > 0's
    the module of round r - 1; the module is refit on all rounds' data after each."""
    for name, value in (("n_tasks", n_tasks), ("n_steps", n_steps), ("rounds", rounds), ("epochs", epochs)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    th.manual_seed(seed)
    module = AdaptationModule(history)
    config = NavConfig.from_kwargs(**env_kwargs)
    tasks = carml_envs.sample_tasks(n_tasks, "train", np.random.default_rng(seed), config)
    data: list[tuple[np.ndarray, np.ndarray]] = []
    for r in range(rounds):
        start = time.perf_counter()
        estimator = None if r == 0 else module.eval().estimate
        data.append(collect(model, env_kwargs, tasks, n_steps, history, estimator, seed + r))
        x, y = (np.concatenate(part) for part in zip(*data, strict=True))
        loss = fit(module.train(), x, y, epochs, seed + r)
        log(f"round {r}: {len(x)} steps, loss {loss:.4f}, {time.perf_counter() - start:.0f} s")
    return module.eval()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m carml_tools.identify", description=__doc__.split("\n")[0]
    )
    parser.add_argument("oracle", help="the dynamics oracle's zip (trained with observe_task)")
    parser.add_argument("--out", required=True, help="where the adaptation module is written")
    parser.add_argument("--n-tasks", type=int, default=200, help="training tasks, a sub-env each")
    parser.add_argument("--n-steps", type=int, default=300, help="steps per round and task")
    parser.add_argument("--history", type=int, default=16, help="steps the module reads")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> AdaptationModule:
    from stable_baselines3 import PPO

    from carml_tools.run_files import saved_env_kwargs
    from sb3_maml.common.zip_checks import check_checkpoint

    args = build_parser().parse_args(argv)
    th.set_num_threads(1)
    if not Path(args.oracle).is_file():
        raise ValueError(f"oracle zip not found: {args.oracle}")
    check_checkpoint(args.oracle)  # a truncated or foreign file: a ValueError naming it
    model = PPO.load(args.oracle, device="cpu")
    module = train_adaptation_module(
        model,
        saved_env_kwargs(args.oracle),
        args.n_tasks,
        args.n_steps,
        args.history,
        args.rounds,
        args.epochs,
        args.seed,
    )
    module.save(args.out)
    print(f"wrote {args.out}")
    return module


if __name__ == "__main__":
    try:
        main()
    except ValueError as error:
        print(f"carml_tools.identify: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
