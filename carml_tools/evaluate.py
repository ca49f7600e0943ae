"""Held-out evaluation of trained CarmlNav agents: ``python -m carml_tools.evaluate MODEL.zip [...]``.

One command for every agent. A TD3 / PPO / TRPO model acts with ``predict``, deterministic unless
``--stochastic``, one episode per task (``--episodes-per-task``). A MAML model follows the MAML paper's test
protocol (``evaluate_maml``): per task, ``fast_batch_size`` sampled episodes of the meta-policy, an inner
step on them, and so on; row k scores theta^k with one deterministic episode per task, or with
``--stochastic`` the sampled episodes themselves (the means of ``carml_tools.evaluate_adaptation``).
Every model meets the same held-out test tasks (``sample_tasks(n, split="test")`` after
``reset(seed=seed)``), so rows compare.

An adapted policy depends on the episodes it adapted on, so one adaptation per layout is one draw of a
random variable (and a float32 rounding difference between CPUs is enough to change the draw). MAML's rows
after k >= 1 steps therefore repeat the adaptation ``--adaptation-draws`` times per layout (default 5,
independent samples of the same generator) and score every draw. Per row: success, collision and timeout
rates with 95 % intervals that count the layout as the unit (``cluster_interval``: the mean of per-layout
rates, a Wilson interval at the design-effect sample size, so it covers the variation across layouts and
across draws, and is plain Wilson when every layout has one episode), and the mean return with a 95 %
normal interval over per-layout mean returns. The table is printed and written as markdown and CSV
(``OUT.md``, ``OUT.csv``), and the per-layout outcomes as ``OUT_tasks.csv`` or ``--tasks-out`` (what a rerun
compares with).

Env settings come from the rl_zoo3 run folder next to the model (``<env>/config.yml`` and ``args.yml``,
as ``rl_zoo3.enjoy`` reads them), overridden by ``--env-kwargs``; the env's defaults otherwise.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv

from carml_tools.run_files import run_config, run_env_id, saved_env_kwargs
from sb3_maml.common.evaluation import OUTCOMES, Z95, Episode, classify, episode_records, mean_interval
from sb3_maml.common.zip_checks import check_checkpoint, read_checkpoint_data

if TYPE_CHECKING:
    from carml_envs import CarmlNavEnv, CarmlNavVecEnv

ENV_ID = "CarmlNav-v0"
Predictor = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Row:
    """One line of the evaluation table."""

    model: str
    algo: str
    adaptation_steps: str
    n_tasks: int
    n_episodes: int
    rates: dict[str, tuple[float, float, float]]  # outcome -> (rate, ci_low, ci_high)
    mean_return: tuple[float, float, float]  # (mean, ci_low, ci_high)
    n_draws: int = 1  # adaptation draws per task (1: the row does not depend on sampled adaptation data)
    per_task: tuple[TaskRecord, ...] = ()


@dataclass(frozen=True)
class TaskRecord:
    """One task's episodes in a row: their count, how they ended, their mean return."""

    task: int
    n_episodes: int
    counts: dict[str, int]  # outcome -> episodes that ended so
    mean_return: float


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion: sensible at 0 % and 100 %, unlike the normal one."""
    if n <= 0:
        raise ValueError(f"wilson_interval needs n >= 1 trials, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes}")
    return _wilson_real(successes / n, float(n), z)


def cluster_interval(
    task_rates: Sequence[float], n_episodes: int, z: float = Z95
) -> tuple[float, float, float]:
    """Mean of per-task rates and its 95 % interval with the task as the unit of sampling.

    Episodes of one task (its adaptation draws, its sampled episodes) are correlated, so counting them as
    independent Bernoulli trials would understate the error. The variance of the mean is estimated from the
    spread of the per-task rates (ddof 0, the cluster-robust estimate) and turned into Kish's effective
    sample size ``p(1 - p) / var``, clipped to [tasks, episodes]; the Wilson interval at that size stays
    sensible at 0 % and 100 %. With one episode per task this is exactly the Wilson interval of the
    episodes; where every task has the same rate 0 or 1 it takes the tasks as the sample (conservative).
    """
    rates = np.asarray(task_rates, dtype=np.float64)
    n_tasks = rates.size
    if n_tasks == 0:
        raise ValueError("cluster_interval needs at least one task")
    if n_episodes < n_tasks:
        raise ValueError(f"n_episodes ({n_episodes}) must be at least the number of tasks ({n_tasks})")
    p = float(rates.mean())
    var = float(rates.var()) / n_tasks
    binomial = p * (1.0 - p)
    n_eff = float(n_tasks) if var <= 0.0 or binomial <= 0.0 else binomial / var
    n_eff = min(max(n_eff, float(n_tasks)), float(n_episodes))
    low, high = _wilson_real(p, n_eff, z)
    return p, low, high


def _wilson_real(p: float, n: float, z: float) -> tuple[float, float]:
    """The Wilson score interval at a proportion ``p`` and a real sample size ``n``; at p = 0 (1) the bound
    is exactly 0 (1), where rounding would leave ~1e-18."""
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if p <= 0.0 else max(0.0, centre - half)
    high = 1.0 if p >= 1.0 else min(1.0, centre + half)
    return low, high


def task_records(episodes: Sequence[Episode]) -> tuple[TaskRecord, ...]:
    """Episodes grouped by task, in task order."""
    by_task: dict[int, list[Episode]] = {}
    for e in episodes:
        by_task.setdefault(e.task, []).append(e)
    return tuple(
        TaskRecord(
            task,
            len(group),
            {o: sum(e.outcome == o for e in group) for o in OUTCOMES},
            float(np.mean([e.ret for e in group])),
        )
        for task, group in sorted(by_task.items())
    )


def summarize(
    episodes: Sequence[Episode], model: str, algo: str, adaptation_steps: str, n_draws: int = 1
) -> Row:
    """Aggregate episodes into a table row with confidence intervals (``cluster_interval`` for the rates,
    ``mean_interval`` over per-task mean returns)."""
    if not episodes:
        raise ValueError("summarize needs at least one episode")
    bad = {e.outcome for e in episodes} - set(OUTCOMES)
    if bad:
        raise ValueError(f"unknown outcomes {sorted(bad)}; valid: {OUTCOMES}")
    return summarize_tasks(task_records(episodes), model, algo, adaptation_steps, n_draws)


def summarize_tasks(
    per_task: Sequence[TaskRecord], model: str, algo: str, adaptation_steps: str, n_draws: int = 1
) -> Row:
    """A table row of some tasks' records (``summarize``'s intervals, the task the unit of sampling)."""
    n_episodes = sum(t.n_episodes for t in per_task)
    rates = {
        outcome: cluster_interval([t.counts[outcome] / t.n_episodes for t in per_task], n_episodes)
        for outcome in OUTCOMES
    }
    returns = mean_interval([t.mean_return for t in per_task])
    return Row(
        model, algo, adaptation_steps, len(per_task), n_episodes, rates, returns, n_draws, tuple(per_task)
    )


def split_by_steering_gain(rows: Sequence[Row], tasks: Sequence[Any]) -> list[tuple[str, Row]]:
    """Each row again on the tasks whose car steers normally (gain > 0) and on those with a reversed linkage
    (gain < 0), for ``CarmlNavDynamics-v0``: what a car's sign does to a policy; [] for tasks without
    random dynamics (every gain 1)."""
    gains = [task.dynamics.steer_gain for task in tasks]
    if all(g == 1.0 for g in gains):
        return []
    split = []
    for row in rows:
        for label, keep in (("gain > 0", lambda g: g > 0), ("gain < 0", lambda g: g < 0)):
            records = [t for t in row.per_task if keep(gains[t.task])]
            if records:
                split.append(
                    (label, summarize_tasks(records, row.model, row.algo, row.adaptation_steps, row.n_draws))
                )
    return split


def rollout(venv: VecEnv, predictor: Predictor, task_ids: Sequence[int]) -> list[Episode]:
    """Run the first episode of every sub-env of ``venv`` to its end; ``predictor`` maps the batch of all
    sub-envs' observations to their actions (a policy, or ``per_task_predictor``'s per-task parameters).

    The tasks must already be set on the sub-envs (``reset_task``). Sub-envs that finish keep stepping
    (auto-reset) until all are done, but only their first episode is recorded.
    """
    n = venv.num_envs
    if len(task_ids) != n:
        raise ValueError(f"need one task id per sub-env ({n}), got {len(task_ids)}")
    obs = cast(np.ndarray, venv.reset())  # CarmlNav's Box observations
    xy = venv.get_attr("config", indices=[0])[0].position_slice
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=int)
    paths: list[list[np.ndarray]] = [[o[xy].copy()] for o in obs]
    episodes: dict[int, Episode] = {}
    while len(episodes) < n:
        step_obs, rewards, dones, infos = venv.step(predictor(obs))
        obs = cast(np.ndarray, step_obs)
        for i in range(n):
            if i in episodes:
                continue
            returns[i] += rewards[i]
            lengths[i] += 1
            last = infos[i].get("terminal_observation", obs[i]) if dones[i] else obs[i]
            paths[i].append(np.asarray(last[xy], dtype=np.float64).copy())
            if dones[i]:
                episodes[i] = Episode(
                    task_ids[i], float(returns[i]), classify(infos[i]), int(lengths[i]), np.array(paths[i])
                )
    return [episodes[i] for i in range(n)]


def make_eval_env(n_envs: int, env_kwargs: dict[str, Any], seed: int) -> CarmlNavVecEnv:
    """The batched CarmlNav vector env used for evaluation rollouts."""
    import carml_envs

    venv = carml_envs.CarmlNavVecEnv(n_envs, **env_kwargs)
    venv.seed(seed)
    return venv


def held_out_tasks(n_tasks: int, env_kwargs: dict[str, Any], seed: int, split: str = "test") -> list[Any]:
    """The held-out test tasks: ``sample_tasks(n, split="test")`` after ``reset(seed=seed)``.

    ``split="train"`` draws training tasks instead, for probing a setting (a test-time step size, say)
    without looking at the test split.
    """
    import carml_envs  # noqa: F401  (registers CarmlNav-v0)

    if n_tasks < 1:
        raise ValueError(f"n_tasks must be >= 1, got {n_tasks}")
    env = gym.make(ENV_ID, **env_kwargs)
    env.reset(seed=seed)
    tasks = cast("CarmlNavEnv", env.unwrapped).sample_tasks(n_tasks, split=split)
    env.close()
    return list(tasks)


def episodes_on_tasks(
    predictor: Predictor,
    tasks: Sequence[Any],
    env_kwargs: dict[str, Any],
    seed: int = 0,
    task_ids: Sequence[int] | None = None,
) -> list[Episode]:
    """One episode on each task, sub-env i holding ``tasks[i]``, all stepped together in one vector env;
    the records carry ``task_ids[i]`` (default i)."""
    venv = make_eval_env(len(tasks), env_kwargs, seed)
    for i, task in enumerate(tasks):
        venv.env_method("reset_task", task, indices=[i])
    episodes = rollout(venv, predictor, list(range(len(tasks))) if task_ids is None else list(task_ids))
    venv.close()
    return episodes


def evaluate_policy_on_tasks(
    model: BaseAlgorithm,
    tasks: Sequence[Any],
    env_kwargs: dict[str, Any],
    episodes_per_task: int = 1,
    deterministic: bool = True,
    seed: int = 0,
) -> list[Episode]:
    """Episodes of ``model.predict`` on every task, all tasks stepped together in one vector env."""
    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    task_ids = [t for t in range(len(tasks)) for _ in range(episodes_per_task)]

    def predict(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=deterministic)[0]

    return episodes_on_tasks(predict, [tasks[t] for t in task_ids], env_kwargs, seed, task_ids)


def evaluate_model(
    model: BaseAlgorithm,
    algo: str,
    name: str,
    tasks: Sequence[Any],
    env_kwargs: dict[str, Any],
    args: argparse.Namespace,
) -> list[Row]:
    """Table rows of one model: one for a plain policy, one per adaptation step count for MAML."""
    if args.feed_car is not None:
        return [evaluate_fed_car(model, algo, name, tasks, env_kwargs, car, args) for car in args.feed_car]
    if algo == "maml":
        return evaluate_maml(model, name, tasks, env_kwargs, args)
    if algo == "pearl":
        return evaluate_pearl(model, name, tasks, env_kwargs, args)
    if algo == "ppo_lstm":  # RL²: one trial of K episodes per task, its last episode scored
        from carml_tools.trial_evaluation import evaluate_trials, saved_episodes_per_trial

        k = args.episodes_per_trial or saved_episodes_per_trial(run_config(name, run_env_id(name)))
        episodes = evaluate_trials(model, tasks, env_kwargs, k, not args.stochastic, args.seed)
        return [summarize(episodes, name, algo, f"trial of {k}")]
    episodes = evaluate_policy_on_tasks(
        model,
        tasks,
        env_kwargs,
        args.episodes_per_task or 1,
        deterministic=not args.stochastic,
        seed=args.seed,
    )
    return [summarize(episodes, name, algo, "-")]


def evaluate_fed_car(
    model: BaseAlgorithm,
    algo: str,
    name: str,
    tasks: Sequence[Any],
    env_kwargs: dict[str, Any],
    car: str,
    args: argparse.Namespace,
) -> Row:
    """The dynamics oracle's row with its car entries fed ``car`` (``carml_tools.identify``): ``nominal``,
    or the path of an adaptation module whose estimate from the steps so far is fed; one episode per task."""
    from carml_envs import NavConfig
    from carml_tools import identify

    config = NavConfig.from_kwargs(**env_kwargs)
    if car == "nominal":
        estimator, history, label = identify.nominal_car, 1, "the nominal car"
    else:
        module = identify.AdaptationModule.load(car)
        estimator, history, label = module.estimate, module.history, f"RMA's estimate ({car})"
    predictor = identify.fed_predictor(model, config, estimator, history, not args.stochastic)
    episodes = episodes_on_tasks(predictor, tasks, env_kwargs, args.seed)
    return summarize(episodes, f"{name} fed {label}", algo, "-")


def evaluate_maml(
    model: Any, name: str, tasks: Sequence[Any], env_kwargs: dict[str, Any], args: argparse.Namespace
) -> list[Row]:
    """MAML's test protocol, one row per requested step count k. Per task, the meta-policy samples
    ``fast_batch_size`` episodes (``--adaptation-episodes``), an inner step on them gives theta^1, which
    samples as many for the next step, and so on (the adaptation of ``sb3_maml.adaptation_path``, seeded
    alike). Row k scores theta^k: with deterministic actions (the default) one episode per task; with
    ``--stochastic`` the sampled episodes themselves (what ``evaluate_adaptation`` averages).

    The whole adaptation is repeated ``--adaptation-draws`` times (independent draws of one generator,
    seeded once with ``--seed``; draw 0 is the single-draw protocol), and every row that depends on sampled
    data pools its draws. The deterministic meta-policy's row (k = 0) is the same in every draw and is
    scored once.
    """
    import torch as th

    from sb3_maml.common.adaptation import adaptation_path

    n_episodes = args.adaptation_episodes or model.fast_batch_size
    n_draws = getattr(args, "adaptation_draws", 1)
    steps = sorted(set(args.num_steps))
    if not steps or steps[0] < 0:
        raise ValueError(f"--num-steps must be integers >= 0, got {args.num_steps}")
    venv = make_eval_env(len(tasks) * n_episodes, env_kwargs, args.seed)
    th.manual_seed(args.seed)
    pooled: dict[int, list[Episode]] = {k: [] for k in steps}
    draws = {k: n_draws if (k > 0 or args.stochastic) else 1 for k in steps}
    needs_sampling = steps[-1] > 0 or args.stochastic
    for draw in range(n_draws if needs_sampling else 1):
        path = adaptation_path(
            model, venv, list(tasks), steps[-1], n_episodes, args.fast_lr, sample_last=args.stochastic
        )
        for k, params, episodes in path:
            if k not in steps or draw >= draws[k]:
                continue
            if args.stochastic:
                assert episodes is not None  # sample_last: every step's episodes are sampled
                records = episode_records(episodes, venv.config.position_slice)
            else:
                records = episodes_on_tasks(
                    per_task_predictor(model.policy, params), tasks, env_kwargs, args.seed
                )
            pooled[k] += records
    venv.close()
    label = type(model).__name__.lower()  # "maml" or "promp": the meta-learners adapt alike
    return [summarize(pooled[k], name, label, str(k), draws[k]) for k in steps]


def evaluate_pearl(
    model: Any, name: str, tasks: Sequence[Any], env_kwargs: dict[str, Any], args: argparse.Namespace
) -> list[Row]:
    """PEARL's test protocol, one row per requested number k of context episodes (``--num-steps``). Per
    task, context episodes are collected by posterior sampling (the first with z from the prior, each next
    one with z from the posterior of those before, sampled actions: ``PEARL.posterior_path``); row k scores
    the posterior after k of them: with deterministic actions (the default) one episode per task on its
    mean, with ``--stochastic`` context episode k + 1 itself (z sampled, actions sampled). Repeated
    ``--adaptation-draws`` times as MAML's rows (the deterministic prior row, k = 0, once)."""
    import torch as th

    steps = sorted(set(args.num_steps))
    if not steps or steps[0] < 0:
        raise ValueError(f"--num-steps must be integers >= 0, got {args.num_steps}")
    venv = make_eval_env(len(tasks), env_kwargs, args.seed)
    th.manual_seed(args.seed)
    n_draws = getattr(args, "adaptation_draws", 1)
    draws = {k: n_draws if (k > 0 or args.stochastic) else 1 for k in steps}
    pooled: dict[int, list[Episode]] = {k: [] for k in steps}
    for draw in range(n_draws if steps[-1] > 0 or args.stochastic else 1):
        for k, mu, _, episodes in model.posterior_path(list(tasks), steps[-1], 1, env=venv):
            if k not in steps or draw >= draws[k]:
                continue
            if args.stochastic:
                pooled[k] += episode_records(episodes, venv.config.position_slice)
            else:
                pooled[k] += episodes_on_tasks(
                    latent_predictor(model.policy, mu), tasks, env_kwargs, args.seed
                )
    venv.close()
    return [summarize(pooled[k], name, "pearl", str(k), draws[k]) for k in steps]  # k: context episodes


def latent_predictor(policy: Any, z: Any) -> Predictor:
    """obs [M, D] -> PEARL's deterministic action on sub-env m's observation with task m's z ``z[m]``."""
    import torch as th

    def predict(obs: np.ndarray) -> np.ndarray:
        if len(obs) != z.shape[0]:
            raise ValueError(f"latent_predictor acts on all {z.shape[0]} tasks at once, got {len(obs)}")
        obs_t = th.as_tensor(np.asarray(obs, dtype=np.float32))
        with th.no_grad():
            scaled = policy.actor(policy.condition(obs_t, z), deterministic=True)
        return policy.unscale_action(scaled.cpu().numpy())

    return predict


def per_task_predictor(policy: Any, params: Any) -> Predictor:
    """obs [M, D] -> the deterministic action of task m's parameters ``params[m]`` on ``obs[m]``, in one
    batched forward (sub-env m of the evaluation env holds task m)."""
    import torch as th

    low, high = policy.action_space.low, policy.action_space.high

    def predict(obs: np.ndarray) -> np.ndarray:
        if len(obs) != params.shape[0]:
            raise ValueError(
                f"per_task_predictor acts on all {params.shape[0]} tasks at once, got {len(obs)} observations"
            )
        obs_t = th.as_tensor(np.asarray(obs, dtype=np.float32), dtype=params.dtype).unsqueeze(1)
        with th.no_grad():
            mean, _ = policy.mean_log_std(params, obs_t)
        return np.clip(mean[:, 0].cpu().numpy(), low, high)

    return predict


def adapted_predictor(
    model: Any, tasks: Sequence[Any], env_kwargs: dict[str, Any], num_steps: int = 1, seed: int = 0
) -> Predictor:
    """For sub-env m holding task m, the deterministic action of the MAML policy adapted to task m with
    ``num_steps`` steps."""
    import torch as th

    from sb3_maml.common.adaptation import adaptation_path

    n_episodes = model.fast_batch_size
    venv = make_eval_env(len(tasks) * n_episodes, env_kwargs, seed)
    th.manual_seed(seed)
    path = adaptation_path(model, venv, list(tasks), num_steps, n_episodes, sample_last=False)
    params = list(path)[-1][1]  # theta^num_steps, one row per task
    venv.close()
    return per_task_predictor(model.policy, params)


def task_predictor(
    model: Any, algo: str, tasks: Sequence[Any], env_kwargs: dict[str, Any], seed: int = 0
) -> Predictor:
    """What acts on sub-env m holding ``tasks[m]`` for pictures: TD3 / PPO their deterministic policy,
    MAML after one inner step on that task."""
    if algo == "maml":
        return adapted_predictor(model, tasks, env_kwargs, num_steps=1, seed=seed)
    return lambda obs: model.predict(obs, deterministic=True)[0]


# Stock SB3 algorithms the table can score with their own ``predict``; MAML is the one that adapts, and
# ppo_lstm (sb3-contrib's RecurrentPPO on sb3_maml.TrialWrapper, RL²) adapts in its memory over a trial.
SB3_ALGOS = ("td3", "ppo", "trpo", "ppo_lstm")
# sb3_maml's: the gradient-based meta-learners ("maml", MAML or ProMP) and PEARL, which infers z.
META_ALGOS = ("maml", "pearl")


def detect_algo(model_path: str | Path) -> str:
    """The zip's algorithm from its policy class: ``"maml"`` for sb3_maml's policies (MAML or ProMP, which
    adapt alike), ``"td3"`` for SB3's TD3 policy, ``"ppo"`` for SB3's ActorCriticPolicy (PPO, A2C or
    sb3-contrib's TRPO, which act alike: pass ``--algo trpo`` for TRPO zips)."""
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.td3.policies import TD3Policy

    data, _, _ = load_from_zip_file(model_path, load_data=True, device="cpu")
    policy_class = data.get("policy_class") if data else None
    if not isinstance(policy_class, type):
        raise ValueError(f"{model_path}: no policy class in the zip; pass --algo (td3, ppo or maml)")
    if policy_class.__module__.startswith("sb3_maml.pearl"):
        return "pearl"
    if policy_class.__module__.startswith("sb3_maml"):
        return "maml"
    if issubclass(policy_class, TD3Policy):
        return "td3"
    if issubclass(policy_class, RecurrentActorCriticPolicy):
        return "ppo_lstm"
    if issubclass(policy_class, ActorCriticPolicy):
        return "ppo"
    raise ValueError(
        f"{model_path}: cannot tell the algorithm of policy {policy_class.__name__}; pass --algo"
    )


def load_model(model_path: str | Path, algo: str) -> BaseAlgorithm:
    """Load a zip with the algorithm's class (on CPU, without an env)."""
    if algo == "td3":
        from stable_baselines3 import TD3

        return TD3.load(model_path, device="cpu")
    if algo == "ppo":
        from stable_baselines3 import PPO

        return PPO.load(model_path, device="cpu")
    if algo == "trpo":
        from sb3_contrib import TRPO

        return TRPO.load(model_path, device="cpu")
    if algo == "ppo_lstm":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO.load(model_path, device="cpu")
    if algo == "maml":  # sb3_maml's meta-learners, told apart by ProMP's own hyperparameters in the data
        from sb3_maml import MAML, ProMP

        promp = "outer_learning_rate" in read_checkpoint_data(model_path)
        return (ProMP if promp else MAML).load(model_path, device="cpu")
    if algo == "pearl":
        from sb3_maml import PEARL

        return PEARL.load(model_path, device="cpu")
    raise ValueError(f"unknown algo {algo!r}; valid: {', '.join((*SB3_ALGOS, *META_ALGOS))}")


def parse_kwargs(items: Sequence[str]) -> dict[str, Any]:
    """``key:value`` pairs as rl_zoo3's ``--env-kwargs`` takes them (values read as Python literals)."""
    import ast

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--env-kwargs expects key:value pairs, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def format_row(row: Row) -> dict[str, str]:
    """Table cells as text: percentages with their interval, return with its interval."""

    def pct(outcome: str) -> str:
        p, lo, hi = row.rates[outcome]
        return f"{100 * p:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"

    mean, lo, hi = row.mean_return
    return {
        "model": row.model,
        "algo": row.algo,
        "adaptation steps": row.adaptation_steps,
        "tasks": str(row.n_tasks),
        "draws": str(row.n_draws),
        "episodes": str(row.n_episodes),
        "success % [95% CI]": pct("success"),
        "collision % [95% CI]": pct("collision"),
        "timeout % [95% CI]": pct("timeout"),
        "mean return [95% CI]": f"{mean:.1f} [{lo:.1f}, {hi:.1f}]",
    }


def markdown_table(rows: Sequence[Row], groups: Sequence[str] | None = None) -> str:
    """The rows as a GitHub markdown table (with ``groups``, a first column naming each row's tasks)."""
    cells = [format_row(r) for r in rows]
    if groups is not None:
        cells = [{"tasks of": group, **c} for group, c in zip(groups, cells, strict=True)]
    header = list(cells[0])
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(c[h] for h in header) + " |" for c in cells]
    return "\n".join(lines) + "\n"


def write_csv(rows: Sequence[Row], path: Path) -> None:
    """Machine-readable table: one column per number (rates in [0, 1])."""
    fields = ["model", "algo", "adaptation_steps", "n_tasks", "n_draws", "n_episodes"]
    for outcome in OUTCOMES:
        fields += [f"{outcome}_rate", f"{outcome}_ci_low", f"{outcome}_ci_high"]
    fields += ["mean_return", "return_ci_low", "return_ci_high"]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(fields)
        for r in rows:
            values: list[Any] = [r.model, r.algo, r.adaptation_steps, r.n_tasks, r.n_draws, r.n_episodes]
            for outcome in OUTCOMES:
                values += list(r.rates[outcome])
            writer.writerow(values + list(r.mean_return))


TASK_FIELDS = ["model", "algo", "adaptation_steps", "n_draws", "task", "n_episodes", *OUTCOMES, "mean_return"]


def write_task_csv(rows: Sequence[Row], path: Path) -> None:
    """Per-task outcomes of every row (episode counts per outcome, mean return): what a rerun on the first
    tasks of the same list compares with."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(TASK_FIELDS)
        for r in rows:
            for t in r.per_task:
                counts = [t.counts[o] for o in OUTCOMES]
                writer.writerow(
                    [
                        r.model,
                        r.algo,
                        r.adaptation_steps,
                        r.n_draws,
                        t.task,
                        t.n_episodes,
                        *counts,
                        t.mean_return,
                    ]
                )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m carml_tools.evaluate", description=__doc__.split("\n")[0]
    )
    parser.add_argument("models", nargs="+", help="model zips (rl_zoo3's logs/<algo>/<env>_<n>/<env>.zip)")
    parser.add_argument("--algo", choices=["auto", *SB3_ALGOS, *META_ALGOS], default="auto")
    parser.add_argument("--n-tasks", type=int, default=100, help="held-out test tasks (default 100)")
    parser.add_argument(
        "--episodes-per-task",
        type=int,
        default=None,
        help="TD3/PPO: episodes per task (default 1; more only differ with --stochastic). MAML scores one "
        "deterministic episode per task, or with --stochastic its adaptation episodes",
    )
    parser.add_argument(
        "--num-steps",
        type=int,
        nargs="+",
        default=[0, 1],
        help="MAML: adaptation steps; PEARL: context episodes",
    )
    parser.add_argument(
        "--episodes-per-trial",
        type=int,
        default=None,
        help="ppo_lstm (RL²): K, the episodes of one task per trial, the last one scored (default: the run's "
        "TrialWrapper setting in its config.yml, else 5)",
    )
    parser.add_argument(
        "--adaptation-episodes",
        type=int,
        default=None,
        help="MAML: sampled episodes per task and inner step (default: the model's fast_batch_size)",
    )
    parser.add_argument(
        "--adaptation-draws",
        type=int,
        default=5,
        help="MAML: independent adaptations per task, pooled in every row after k >= 1 steps (and in "
        "every --stochastic row); default 5",
    )
    parser.add_argument(
        "--fast-lr",
        type=float,
        default=None,
        help="MAML: inner step size at test time (default: the model's fast_lr, or its learned "
        "per-parameter sizes with learn_fast_lr, which a given value replaces)",
    )
    parser.add_argument(
        "--stochastic",
        action="store_true",
        help="sample actions (PPO; SB3's TD3 acts deterministically regardless); MAML: score its sampled "
        "adaptation episodes at every step",
    )
    parser.add_argument(
        "--feed-car",
        nargs="+",
        default=None,
        metavar="nominal|MODULE.pt",
        help="CarmlNavDynamics-v0's oracle: a row per value, acting on the nominal car (nominal) or on an "
        "adaptation module's estimate (carml_tools.identify's file) in place of the true car",
    )
    parser.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE")
    parser.add_argument("--seed", type=int, default=0, help="seed of the test tasks and the rollouts")
    parser.add_argument(
        "--split",
        choices=["test", "train"],
        default="test",
        help="the task split scored: test (held out, default) or train, to probe a setting such as "
        "--fast-lr without tuning on the test tasks",
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (1, as MAML trains: same figures everywhere)"
    )
    parser.add_argument(
        "--out", default="results/evaluation", help="writes OUT.md, OUT.csv and OUT_tasks.csv (per task)"
    )
    parser.add_argument(
        "--tasks-out",
        default=None,
        help="the per-task CSV's path instead of OUT_tasks.csv (the documented tables keep theirs in "
        "tests/data/, where the reruns that compare with it read it)",
    )
    return parser


def check_model_files(paths: Sequence[str | Path]) -> None:
    """ValueError naming every path that is missing or not a readable SB3 zip (corrupt, truncated)."""
    problems = []
    for path in paths:
        if not Path(path).is_file():  # the CLI takes exact paths: no SB3 ``.zip`` guessing
            problems.append(f"model file not found: {path}")
            continue
        try:
            check_checkpoint(path)
        except ValueError as error:
            problems.append(str(error))
    if problems:
        raise ValueError("; ".join(problems))


PLAIN_ALGOS = ("ppo", "trpo", "td3")  # what --feed-car can feed: a policy that acts on its observation


def check_feed_car(args: argparse.Namespace) -> None:
    """ValueError, before any work, unless every model is a plain policy, every ``--feed-car`` value is
    ``nominal`` or a readable adaptation module, and no option that --feed-car's rows ignore is given."""
    from carml_tools import identify

    ignored = ("episodes_per_task", "adaptation_episodes", "fast_lr")
    given = [f"--{name.replace('_', '-')}" for name in ignored if getattr(args, name) is not None]
    if given:
        raise ValueError(f"--feed-car scores one episode per task: {', '.join(given)} does not apply")
    for model_path in args.models:
        algo = detect_algo(model_path) if args.algo == "auto" else args.algo
        if algo not in PLAIN_ALGOS:
            raise ValueError(
                f"--feed-car feeds a plain oracle policy ({', '.join(PLAIN_ALGOS)}); {model_path} is {algo}"
            )
    for car in args.feed_car:
        if car != "nominal":
            identify.AdaptationModule.load(car)


def main(argv: Sequence[str] | None = None) -> list[Row]:
    """Evaluate every model on the same held-out tasks; print and write the table."""
    args = build_parser().parse_args(argv)
    check_model_files(args.models)  # before any work, not after the first model's minutes
    if args.feed_car is not None:
        check_feed_car(args)
    names = ("threads", "n_tasks", "episodes_per_task", "adaptation_episodes", "adaptation_draws")
    for name in (*names, "episodes_per_trial"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.fast_lr is not None and not (np.isfinite(args.fast_lr) and args.fast_lr >= 0):
        raise ValueError(f"--fast-lr must be a finite number >= 0, got {args.fast_lr}")
    import torch as th

    th.set_num_threads(args.threads)
    from tqdm.auto import tqdm

    rows: list[Row] = []
    by_gain: list[tuple[str, Row]] = []  # the dynamics family's rows split by the sign of the steering gain
    # A progress bar on a terminal (tqdm leaves it out when stderr is not one), one line per model anyway.
    bar = tqdm(args.models, desc="models", unit="model", file=sys.stderr, disable=not sys.stderr.isatty())
    for model_path in bar:
        tqdm.write(f"evaluating {model_path} on {args.n_tasks} held-out tasks", file=sys.stderr)
        algo = detect_algo(model_path) if args.algo == "auto" else args.algo
        env_kwargs = {**saved_env_kwargs(model_path), **parse_kwargs(args.env_kwargs)}
        tasks = held_out_tasks(args.n_tasks, env_kwargs, args.seed, args.split)
        model = load_model(model_path, algo)
        model_rows = evaluate_model(model, algo, str(model_path), tasks, env_kwargs, args)
        rows += model_rows
        by_gain += split_by_steering_gain(model_rows, tasks)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Appended, not with_suffix: a dotted stem such as results/lr0.05 must not lose its ".05".
    md, csv, tasks_csv = (out.with_name(out.name + end) for end in (".md", ".csv", "_tasks.csv"))
    if args.tasks_out is not None:
        tasks_csv = Path(args.tasks_out)
        tasks_csv.parent.mkdir(parents=True, exist_ok=True)
    table = markdown_table(rows)
    if by_gain:  # after the main table, which stays the same for every family
        split = markdown_table([row for _, row in by_gain], [group for group, _ in by_gain])
        table += "\nSplit by the sign of the steering gain (a reversed linkage: gain < 0):\n\n" + split
    md.write_text(table)
    write_csv(rows, csv)
    write_task_csv(rows, tasks_csv)
    sys.stdout.write(table)
    print(f"wrote {md}, {csv} and {tasks_csv}")
    return rows


if __name__ == "__main__":
    try:
        main()
    except ValueError as error:  # bad arguments or model files: one line, status 2 (argparse's convention)
        print(f"carml_tools.evaluate: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
