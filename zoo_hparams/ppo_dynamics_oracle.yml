# Oracle PPO on CarmlNavDynamics-v0 (each task's car has hidden steering and speed parameters), with observe_task: the hidden quantities are
# appended to the observation, so one policy can be optimal on every task: the family's upper bound.
# ppo.yml's settings otherwise, for 2e7 transitions (about 17 min on the AMD EPYC). make reproduce EXP=ppo_dynamics_oracle
CarmlNavDynamics-v0:
  n_timesteps: !!float 2e7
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
    collision_penalty: 100.0
    observe_task: true  # the hidden quantities appended: the upper bound
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: ppo/CarmlNavDynamics-v0_2
