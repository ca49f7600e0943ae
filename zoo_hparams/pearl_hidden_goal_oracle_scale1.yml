# PEARL with the goal shown and reward scale 1: pearl_hidden_goal_oracle.yml with one change, reward_scale 1
# (the paper: 5). A lever measured on its own: the family's collision penalty (100) times the paper's scale
# gives -500 per collision in the critic's target, and the shown-goal row (scale 5) reached 15 % on held-out
# tasks (deterministic; 30 % sampled) where the PPO oracle, shown the same goal, reaches 70 %. If the scale
# limits SAC here, this row moves toward the oracle.
# make reproduce EXP=pearl_hidden_goal_oracle_scale1
CarmlNavHiddenGoal-v0:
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
    observe_task: true  # the goal appended: the RL part's ceiling at this budget
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pearl/CarmlNavHiddenGoal-v0_4
