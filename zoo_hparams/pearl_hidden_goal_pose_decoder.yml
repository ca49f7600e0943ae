# PEARL on the hidden goal, pose context, reward scale 1, KL weight 0.004 and a reward decoder:
# pearl_hidden_goal_pose_scale1.yml plus reward_decoder_coef 1.0. On the full context the decoder did not
# help (pearl_hidden_goal_decoder.yml); fitted to the known goals by supervised learning, the same encoder
# holds the goal from the pose context (investigations/pearl_encoder_capacity.py), so the pose context and a
# direct reward signal are tried together.
# make reproduce EXP=pearl_hidden_goal_pose_decoder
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
  kl_lambda: 0.004
  reward_decoder_coef: 1.0
  reward_scale: 1.0
  context_obs: [129, 130, 131]
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pearl/CarmlNavHiddenGoal-v0_9
