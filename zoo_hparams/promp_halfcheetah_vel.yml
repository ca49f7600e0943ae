# ProMP on HalfCheetahVel-v0 beside maml_halfcheetah_vel.yml: the same 40 tasks x 20 episodes x 200 steps,
# 2x100 ReLU policy and inner step (fast_lr 0.1), ProMP's outer step at its reference settings (5 Adam
# epochs at 1e-3, clip 0.3, a fixed inner KL penalty of 5e-4), 500 meta-iterations.
# make reproduce EXP=promp_halfcheetah_vel
HalfCheetahVel-v0:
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
  learning_rate: !!float 1e-3
  n_epochs: 5
  clip_range: 0.3
  init_inner_kl_penalty: !!float 5e-4
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 500
