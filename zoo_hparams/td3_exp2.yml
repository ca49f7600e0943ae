# TD3-2 of the CARML paper: TD3-1 with R2 (+200 goal, -100 collision, -1 otherwise).
# python -m rl_zoo3.train --algo td3 --env CarmlNav-v0 --gym-packages carml_envs --conf-file zoo_hparams/td3_exp2.yml
CarmlNav-v0:
  n_timesteps: !!float 1e5
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=[256, 256])"
  buffer_size: 20000
  learning_starts: 10000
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
    reward: "r2"
