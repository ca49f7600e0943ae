# PEARL on CarmlNavDynamics-v0 with reward scale 1: pearl_dynamics.yml with one change, reward_scale 1 (the
# paper: 5). pearl_dynamics.yml (scale 5, collision penalty 100: -500 per collision in the critic's target)
# learned to time out, succeeding on 0 % of held-out tasks with 84-90 % time-outs; this row asks whether the
# scale alone made it timid. It did not: stopped at its 23rd iteration (3.4e5 transitions, 21 min beside two
# other runs, AMD EPYC) for a hidden-goal run, its training success per iteration was the scale-5 run's
# (0 to 0.12 in the first 13 iterations, 0 in 9 of the last 10; docs/reference_pearl_dynamics_scale1_stopped.csv
# beside trained_agents/pearl/CarmlNavDynamics-v0_1's curve.csv).
# make reproduce EXP=pearl_dynamics_scale1
CarmlNavDynamics-v0:
  n_timesteps: !!float 6e5
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=[128, 128], encoder_arch=[128, 128])"
  # One CarmlNavVecEnv slot per task collected in an iteration (n_tasks_sample).
  n_envs: 5
  learning_rate: !!float 3e-4
  buffer_size: 20000
  batch_size: 128
  tau: 0.005
  gamma: 0.99
  gradient_steps: 1000
  latent_dim: 5
  n_train_tasks: 100
  meta_batch_size: 8
  embedding_batch_size: 64
  n_initial_steps: 2000
  n_tasks_sample: 5
  n_steps_prior: 400
  n_steps_posterior: 0
  n_extra_rl_steps_posterior: 400
  kl_lambda: 0.1
  reward_scale: 1.0
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pearl/CarmlNavDynamics-v0_2
