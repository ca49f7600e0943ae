# Stock SB3 PPO on randomized layouts (no task is set, so every episode draws a fresh training layout):
# what a practitioner would train instead of meta-learning. The same 2x100 ReLU actor and initial action
# std as zoo_hparams/maml.yml (plus a 2x100 value net, PPO's critic), the same observation, about MAML's
# budget of real transitions (maml.yml steps ~5e7 real transitions in its 400 iterations).
# Through carml_tools.zoo so that the 400 envs are one batched CarmlNavVecEnv:
# python -m carml_tools.zoo train --algo ppo --env CarmlNav-v0 --conf-file zoo_hparams/ppo.yml
CarmlNav-v0:
  n_timesteps: !!float 5e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  n_steps: 150
  batch_size: 6000
  n_epochs: 5
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  callback: sb3_maml.EpisodeReturnLogger
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    # A crash costs 4 m of progress, not 1 m (the default 25): under the default, steering straight at
    # the goal blind to obstacles (82 % crashes) out-earns standing still by 71 (docs/guide/carmlnav.md, reward table),
    # and MAML's stochastic policy learned exactly that (40-70 % collisions, success stalled at 0.3).
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: ppo/CarmlNav-v0_1
