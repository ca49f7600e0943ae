# MAML on AntVel-v0 at the MAML paper's settings (Finn et al. 2017, Sec. 5.3 and appendix; as
# pytorch-maml-rl's ant-vel config): 40 tasks x 20 episodes x 200 steps, 2x100 ReLU, fast_lr 0.1, one
# inner step, TRPO max_kl 0.01, second order, 500 meta-iterations. The Ant steps about 4x slower than
# the HalfCheetah here (3,800 vs 14,600 steps/s).
# make reproduce EXP=maml_ant_vel
AntVel-v0:
  n_timesteps: !!float 1.6e8
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  n_envs: 20
  meta_batch_size: 40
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
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 500
