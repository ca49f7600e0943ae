# TD3-3 of the CARML paper: TD3-1 (R1 with the +200 bonus) with 1M samples, buffer 100k, warm-up 90k.
# python -m rl_zoo3.train --algo td3 --env CarmlNav-v0 --gym-packages carml_envs --conf-file zoo_hparams/td3_exp3.yml
CarmlNav-v0:
  n_timesteps: !!float 1e6
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=[256, 256])"
  buffer_size: 100000
  learning_starts: 90000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  noise_type: "normal"
  noise_std: 0.1
  # Every episode's return to TensorBoard (SB3 logs only a running mean), for the per-episode figures.
  callback: sb3_maml.EpisodeReturnLogger
  env_kwargs:
    reward: "r1"
    goal_bonus: 200.0
    critical_radius: 0.25
    safety_radius: 0.75
