!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 6000
  - - callback
    - sb3_maml.EpisodeReturnLogger
  - - clip_range
    - 0.2
  - - ent_coef
    - 0.0
  - - env_kwargs
    - collision_penalty: 100.0
      normalize_obs: true
      observe_task: true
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
    - 20000000.0
  - - policy
    - MlpPolicy
  - - policy_kwargs
    - dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5,
      features_extractor_class=__import__('carml_envs.mirrored_car', fromlist=['_']).MirroredCarFeatures)
