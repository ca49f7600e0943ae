!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 6000
  - - clip_range
    - 0.2
  - - ent_coef
    - 0.0
  - - env_kwargs
    - collision_penalty: 100.0
      normalize_obs: true
      relative_goal: true
  - - gae_lambda
    - 0.95
  - - gamma
    - 0.99
  - - learning_rate
    - 0.0003
  - - n_envs
    - 400
  - - n_epochs
    - 5
  - - n_steps
    - 150
  - - n_timesteps
    - 6000000.0
  - - policy
    - MlpLstmPolicy
  - - policy_kwargs
    - dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5,
      lstm_hidden_size=64)
  - - vec_env_wrapper
    - - sb3_maml.TrialVecEnv:
          episodes_per_trial: 5
