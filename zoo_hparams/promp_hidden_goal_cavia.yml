# CAVIA on CarmlNavHiddenGoal-v0: promp_hidden_goal.yml (the outer step that lifted this family most: ProMP
# 4 -> 9 % after one step against MAML's 3 -> 5 %, docs/evaluation_hidden_goal.md) with the inner step on a
# context of 5 numbers joined to the policy's input (the goal is 2), 0 for every task, at step size 0.5
# (see maml_dynamics_cavia.yml); the outer step moves the network only. make reproduce EXP=promp_hidden_goal_cavia
CarmlNavHiddenGoal-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 0.5
  adapted_params: "context"
  context_size: 5
  gamma: 0.99
  gae_lambda: 0.95
  baseline: "linear"
  learning_rate: !!float 1e-3
  n_epochs: 5
  clip_range: 0.3
  init_inner_kl_penalty: !!float 5e-4
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 150
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: promp/CarmlNavHiddenGoal-v0_2
