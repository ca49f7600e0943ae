# Recommended MAML on CarmlNav's default reward (progress toward the goal, collision penalty, goal bonus;
# see carml_envs.rewards): the paper's MAML settings (20 tasks x 20 trajectories, 2x100 ReLU, second
# order, TRPO outer step) with a random start per task, for the paper's budget of 200 meta-iterations
# (n_timesteps = 200 x 240,000, the most transitions one meta-iteration can step; see maml_exp1.yml).
# python -m sb3_maml.zoo train --algo maml --env CarmlNav-v0 --conf-file zoo_hparams/maml.yml
CarmlNav-v0:
  n_timesteps: !!float 4.8e7
  policy: "MlpPolicy"
  # 2x100 ReLU actor, tanh on the action mean (MAMLPolicy); no value net: MAML fits a linear baseline.
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # One CarmlNavVecEnv slot per (task, episode): a meta-batch is sampled in one batched round.
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 0.1
  gamma: 0.99
  gae_lambda: 1.0
  max_kl: 0.01
  cg_iters: 10
  cg_damping: !!float 1e-5
  ls_max_steps: 15
  ls_backtrack_ratio: 0.8
  first_order: false
  # Ends the run at exactly 200 meta-iterations when episodes are shorter than the horizon.
  callback:
    - sb3_maml.zoo.StopAfterMetaIterations:
        max_meta_iterations: 200
  # Goal in the robot's frame and fixed scaling: from world-frame coordinates an MLP must first learn the
  # bearing to the goal (TD3, no obstacles, 30k steps: 0% of goals reached without, 100% with).
  env_kwargs:
    normalize_obs: true
    relative_goal: true
