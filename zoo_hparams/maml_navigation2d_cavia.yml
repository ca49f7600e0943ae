# CAVIA (Zintgraf et al. 2019, "Fast Context Adaptation via Meta-Learning") on Navigation2D-v0:
# maml_navigation2d.yml with the inner step on a context of 5 numbers joined to the policy's input, 0 for
# every task, at the reference code's inner step size for this env (1.0, with 5 context parameters); the
# outer step is the same TRPO through that step, on the network only. make reproduce EXP=maml_navigation2d_cavia
recipe:
  ship: maml/Navigation2D-v0_3
Navigation2D-v0:
  n_timesteps: !!float 2.4e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # One Navigation2DVecEnv slot per (task, episode), the env's declared batched VecEnv.
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  fast_lr: 1.0
  adapted_params: "context"
  context_size: 5
  max_kl: 0.01
  cg_subsample: 0.2
  # The products in bfloat16 where the CPU multiplies it natively (AMX-BF16, AVX-512 BF16) and in float32
  # elsewhere, where bfloat16 is 3-5x slower (sb3_maml.maml.curvature_dtype; docs/misc/benchmarks.md).
  curvature_dtype: "auto"
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 300
