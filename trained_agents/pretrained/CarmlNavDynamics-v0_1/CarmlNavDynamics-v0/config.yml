!!python/object/apply:collections.OrderedDict
- - - baseline
    - value_net
  - - callback
    - - sb3_maml.StopAfterMetaIterations:
          max_meta_iterations: 300
  - - cg_damping
    - 1.0e-05
  - - cg_iters
    - 10
  - - env_kwargs
    - collision_penalty: 100.0
      normalize_obs: true
      relative_goal: true
  - - fast_batch_size
    - 20
  - - fast_lr
    - 0.05
  - - gae_lambda
    - 0.95
  - - gamma
    - 0.99
  - - ls_backtrack_ratio
    - 0.8
  - - ls_max_steps
    - 15
  - - max_kl
    - 0.05
  - - meta_batch_size
    - 20
  - - n_envs
    - 400
  - - n_timesteps
    - 36000000.0
  - - num_inner_steps
    - 0
  - - policy
    - MlpPolicy
  - - policy_kwargs
    - dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5)
