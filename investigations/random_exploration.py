"""How often an untrained policy reaches the goal of a CarmlNav family: what a sparse goal reward would
have to learn from (issue 18). A sparse reward gives a policy-gradient learner no signal until some
episode reaches the goal, so a family whose random episodes never do is an exploration problem before it
is an adaptation one.

Two untrained policies, seeded: ``gaussian`` (actions N(0, 0.6), an SB3 policy at ``log_std_init=-0.5``
before training) and ``forward`` (the same steering, speed |N(0, 0.6)|: a car that never reverses).
Prints the outcome rates of every episode that ends within ``--steps`` steps of ``--n-envs`` worlds.

Usage: ``python investigations/random_exploration.py --env CarmlNavHiddenGoal-v0``; ``--env-kwargs
fixed_start:True goal_radius:1.0`` for a variant.
"""

from __future__ import annotations

import argparse

import numpy as np

import carml_envs
from carml_tools.evaluate import parse_kwargs
from sb3_maml.common.evaluation import OUTCOMES, classify

STD = 0.6  # exp(-0.5): the action std of the recipes' policies (log_std_init -0.5) before training


def outcome_rates(env_id: str, policy: str, n_envs: int, steps: int, seed: int, **kwargs) -> dict[str, float]:
    """Success, collision and time-out rates of the episodes that end within ``steps`` steps."""
    env = carml_envs.CarmlNavVecEnv(n_envs, **{**carml_envs.FAMILIES[env_id], **kwargs})
    env.seed(seed)
    env.reset()
    rng = np.random.default_rng(seed)
    counts = dict.fromkeys(OUTCOMES, 0)
    for _ in range(steps):
        actions = np.clip(rng.normal(0.0, STD, (n_envs, 2)), -1.0, 1.0)
        if policy == "forward":
            actions[:, 0] = np.abs(actions[:, 0])
        _, _, dones, infos = env.step(actions)
        for i in np.flatnonzero(dones):
            counts[classify(infos[i])] += 1
    episodes = sum(counts.values())
    if episodes == 0:
        raise ValueError(f"no episode ended within {steps} steps; raise --steps")
    return {"episodes": episodes, **{k: v / episodes for k, v in counts.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CarmlNavHiddenGoal-v0", choices=sorted(carml_envs.FAMILIES))
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument("--n-envs", type=int, default=400)
    parser.add_argument("--steps", type=int, default=900, help="steps of every world (3 horizons)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    kwargs = parse_kwargs(args.env_kwargs)
    print(f"{args.env} {kwargs or ''}: {args.n_envs} worlds x {args.steps} steps, seed {args.seed}")
    for policy in ("gaussian", "forward"):
        r = outcome_rates(args.env, policy, args.n_envs, args.steps, args.seed, **kwargs)
        print(
            f"  {policy:8s} {r['episodes']:5d} episodes: success {100 * r['success']:.1f} %, "
            f"collision {100 * r['collision']:.1f} %, time-out {100 * r['timeout']:.1f} %"
        )


if __name__ == "__main__":
    main()
