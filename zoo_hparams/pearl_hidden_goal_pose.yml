# PEARL on CarmlNavHiddenGoal-v0 with the context cut to the robot's pose: pearl_hidden_goal.yml with one
# change, context_obs. A context transition there is (s, a, r, s') with all 135 observation entries, and
# the posterior of trained_agents/pearl/CarmlNavHiddenGoal-v0_1 told the held-out tasks apart (two runs
# of one context episode gave a task the nearest posterior means in 16 of 100 tasks) but held nothing of
# their goals (a linear probe from the posterior mean to the goal: R2 below 0 after 1-3 episodes, on the
# training tasks too; python investigations/pearl_goal_probe.py): it keyed z on what the LIDAR shows of a layout, not on
# the rewards, which are where the goal shows (the progress term). Here s and s' carry only the pose
# (x, y, heading: entries 129-131, after the 129 LIDAR ranges), so that what z can hold about a task comes
# through the rewards and the motion. Everything else is pearl_hidden_goal.yml's.
# The run that made trained_agents/pearl/CarmlNavHiddenGoal-v0_2: 69 iterations, 59 min on an AMD EPYC
# beside other runs. make reproduce EXP=pearl_hidden_goal_pose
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
  reward_scale: 5.0
  context_obs: [129, 130, 131]
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pearl/CarmlNavHiddenGoal-v0_2
