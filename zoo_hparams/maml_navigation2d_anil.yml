# ANIL (Raghu et al. 2020, "Rapid Learning or Feature Reuse?") on Navigation2D-v0: maml_navigation2d.yml with
# the inner step on the head only (the last linear layer of the action mean and the log-stds), at MAML's
# step size; the outer step is the same TRPO through that step. make reproduce EXP=maml_navigation2d_anil
recipe:
  ship: maml/Navigation2D-v0_2
Navigation2D-v0:
  n_timesteps: !!float 2.4e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # One Navigation2DVecEnv slot per (task, episode), the env's declared batched VecEnv.
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  fast_lr: 0.1
  adapted_params: "head"
  max_kl: 0.01
  cg_subsample: 0.2
  # The products in bfloat16 where the CPU multiplies it natively (AMX-BF16, AVX-512 BF16) and in float32
  # elsewhere, where bfloat16 is 3-5x slower (sb3_maml.maml.curvature_dtype; docs/misc/benchmarks.md).
  curvature_dtype: "auto"
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 300
