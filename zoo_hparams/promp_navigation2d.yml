# ProMP on Navigation2D-v0 beside maml_navigation2d.yml (the MAML paper's Table 4: -40.41 before and -11.68
# after one step): the same 20 goals x 20 episodes x 100 steps, 2x100 ReLU policy and inner step
# (fast_lr 0.1), with ProMP's outer step at its reference settings (5 Adam epochs at 1e-3, clip 0.3, a fixed
# inner KL penalty of 5e-4), 300 meta-iterations. make reproduce EXP=promp_navigation2d
Navigation2D-v0:
  n_timesteps: !!float 2.4e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  fast_lr: 0.1
  learning_rate: !!float 1e-3
  n_epochs: 5
  clip_range: 0.3
  init_inner_kl_penalty: !!float 5e-4
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 300
