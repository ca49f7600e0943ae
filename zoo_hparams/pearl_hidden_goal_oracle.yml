# PEARL with the goal shown: pearl_hidden_goal.yml with one change, observe_task (the goal appended to the
# observation, as the oracle PPO row ppo_hidden_goal_oracle.yml sees it). It separates PEARL's two parts at
# this budget: if SAC conditioned on z cannot reach goals it is shown, within 6e5 transitions and these
# networks, no encoder can make the hidden-goal row adapt; if it can, the encoder (what z holds) is the gap.
# make reproduce EXP=pearl_hidden_goal_oracle
# pearl_hidden_goal.yml's settings: the paper's algorithm and defaults (a 5-number z,
# KL weight 0.1, reward scale 5, 100 training tasks, 5 collected per iteration with 400 steps from the prior
# and 400 from the posterior, 2000 initial steps per task, 64 context transitions per task, batches of 256
# rows, SAC's step sizes 3e-4, gamma 0.99, tau 0.005), scaled to one sitting on 2 cores:
#   - networks of 2 x 128 (the paper: 3 x 300) and an encoder of 2 x 128 (3 x 200): a gradient step costs
#     about a third, and the zip stays small;
#   - 8 tasks of 128 rows per gradient step (16 of 256) and 1000 gradient steps per iteration (2000), so
#     that about 70 iterations (7e4 gradient steps, each a quarter of the paper's rows) fit 6e5 transitions
#     (whole episodes overshoot each phase's 400 steps: about 5,700 transitions per iteration);
#   - 20,000 transitions kept per task (1e6): about 6,000 arrive per task in the whole run.
# The run that made trained_agents/pearl/CarmlNavHiddenGoal-v0_3: 68 iterations, 47 min on an AMD EPYC
# beside other runs.
# The family's env kwargs are those of its other rows (ppo_hidden_goal.yml, maml_hidden_goal.yml).
# make reproduce EXP=pearl_hidden_goal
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
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
    observe_task: true  # the goal appended: the RL part's ceiling at this budget
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pearl/CarmlNavHiddenGoal-v0_3
