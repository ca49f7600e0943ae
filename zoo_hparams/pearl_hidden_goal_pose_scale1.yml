# PEARL on the hidden goal with the context cut to the pose, reward scale 1 and KL weight 0.004:
# pearl_hidden_goal_pose.yml with reward_scale 1 (the change that lifted the goal-shown row to within 10
# points of the oracle, sampled: pearl_hidden_goal_oracle_scale1.yml) and the KL weight cut by the same
# factor squared, 0.1 / 25. The encoder is trained by the critics' squared error plus kl_lambda times the KL
# to the prior, and at scale 1 that error is about 1/25 of scale 5's, so scale 1 alone weighs the KL 25
# times more and the posterior says less (the runs' losses: docs/reference_pearl_loss_balance.txt;
# pearl_hidden_goal_scale1's posterior std 0.46 after one episode, pearl_hidden_goal's 0.07). 0.004 keeps
# the scale-5 runs' balance of the two.
# make reproduce EXP=pearl_hidden_goal_pose_scale1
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
  reward_scale: 1.0
  context_obs: [129, 130, 131]
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pearl/CarmlNavHiddenGoal-v0_6
