# MAML warm-started from the pretrained baseline (zoo_hparams/pretrained.yml, its shipped final model):
# maml.yml's settings for 150 meta-iterations, starting from the multi-task TRPO policy instead of a
# random one (MAML from scratch plateaued at 66 % success after adaptation; the pretrained policy learns
# the shared skill, driving to the goal past obstacles, in a fraction of the iterations; README, Results).
# make reproduce EXP=maml_warm   (passes -i trained_agents/pretrained/CarmlNav-v0_1/CarmlNav-v0.zip)
CarmlNav-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  # 2x100 ReLU actor, tanh on the action mean (MAMLPolicy); no value net: MAML fits a linear baseline.
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  # One CarmlNavVecEnv slot per (task, episode): a meta-batch is sampled in one batched round.
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 0.05
  gamma: 0.99
  gae_lambda: 0.95
  max_kl: 0.05
  cg_iters: 10
  cg_damping: !!float 1e-5
  ls_max_steps: 15
  ls_backtrack_ratio: 0.8
  first_order: false
  cg_subsample: 0.2
  curvature_dtype: "bfloat16"
  # Ends the run at exactly 150 meta-iterations when episodes are shorter than the horizon.
  callback:
    - sb3_maml.zoo.StopAfterMetaIterations:
        max_meta_iterations: 150
  # Goal in the robot's frame and fixed scaling: from world-frame coordinates an MLP must first learn the
  # bearing to the goal (TD3, no obstacles, 30k steps: 0% of goals reached without, 100% with).
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    # A crash costs 4 m of progress, not 1 m (the default 25): under the default, steering straight at
    # the goal blind to obstacles (82 % crashes) out-earns standing still by 71 (README, reward table),
    # and MAML's stochastic policy learned exactly that (40-70 % collisions, success stalled at 0.3).
    collision_penalty: 100.0
