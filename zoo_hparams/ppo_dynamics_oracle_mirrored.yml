# Oracle PPO on CarmlNavDynamics-v0 (each task's car has hidden steering and speed parameters), told the car
# (observe_task) and shown a car with a reversed linkage as the mirror image of a normal one
# (carml_envs.mirrored_car: the plain oracle, ppo_dynamics_oracle.yml, drove few reversed cars): the
# family's upper bound. ppo_dynamics_oracle.yml's settings otherwise. make reproduce EXP=ppo_dynamics_oracle_mirrored
CarmlNavDynamics-v0:
  n_timesteps: !!float 2e7
  policy: "MlpPolicy"
  # rl_zoo3 evaluates policy_kwargs in its own module, hence the import.
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5, features_extractor_class=__import__('carml_envs.mirrored_car', fromlist=['_']).MirroredCarFeatures)"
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
  ship: ppo/CarmlNavDynamics-v0_3
