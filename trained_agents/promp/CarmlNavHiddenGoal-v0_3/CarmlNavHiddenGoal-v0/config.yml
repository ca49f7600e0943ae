!!python/object/apply:collections.OrderedDict
- - - adapted_params
    - head
  - - baseline
    - linear
  - - callback
    - - sb3_maml.StopAfterMetaIterations:
          max_meta_iterations: 150
  - - clip_range
    - 0.3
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
  - - init_inner_kl_penalty
    - 0.0005
  - - learning_rate
    - 0.001
  - - meta_batch_size
    - 20
  - - n_envs
    - 400
  - - n_epochs
    - 5
  - - n_timesteps
    - 36000000.0
  - - num_inner_steps
    - 1
  - - policy
    - MlpPolicy
  - - policy_kwargs
    - dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)
