# TD3-1 of the CARML paper: R1 (the paper's R1 as written, with the +200 goal bonus and the 0.25 / 0.75 m
# zones; only MAML-1 drops the bonus), buffer 20k, warm-up 10k, 100k samples.
# TD3 settings not given in the CARML paper follow Fujimoto et al.'s TD3 code, which the paper thanks:
# Gaussian exploration noise 0.1, target policy noise 0.2 clipped at 0.5, batch 256, Adam 3e-4, gamma 0.99.
# python -m rl_zoo3.train --algo td3 --env CarmlNav-v0 --gym-packages carml_envs --conf-file zoo_hparams/td3_exp1.yml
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
    reward: "r1"
    goal_bonus: 200.0
    critical_radius: 0.25
    safety_radius: 0.75
