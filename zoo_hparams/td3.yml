# Recommended TD3 on CarmlNav's default reward (progress toward the goal, collision penalty, goal bonus;
# see carml_envs.rewards). The paper's network and TD3 settings, with a replay buffer that keeps the
# whole run (350k transitions) and a shorter warm-up, so that early successes stay in memory.
# python -m rl_zoo3.train --algo td3 --env CarmlNav-v0 --gym-packages carml_envs --conf-file zoo_hparams/td3.yml
CarmlNav-v0:
  n_timesteps: !!float 3.5e5
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=[256, 256])"
  buffer_size: 350000
  learning_starts: 5000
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
  # Goal in the robot's frame and fixed scaling: from world-frame coordinates an MLP must first learn the
  # bearing to the goal (TD3, no obstacles, 30k steps: 0% of goals reached without, 100% with).
  env_kwargs:
    normalize_obs: true
    relative_goal: true
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: td3/CarmlNav-v0_1
