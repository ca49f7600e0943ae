# MAML on Navigation2D-v0, the MAML paper's 2-D point navigation (Finn et al. 2017, Table 4: -40.41 before
# and -11.68 after one step): the library defaults, which are the paper's and pytorch-maml-rl's (20 goals
# x 20 episodes x 100 steps, fast_lr 0.1, max_kl 0.01, second order), 2x100 ReLU, 300 meta-iterations,
# with the curvature levers (cg_subsample 0.2, curvature_dtype "auto"): bfloat16 on an Intel CPU with AMX,
# where benchmarks/navigation2d.py's run took 3.7 min; float32 on an AMD EPYC with AVX2, about 7 min there
# (300 x 1.4 s, benchmarks/meta_iteration.py --case point; bfloat16 would take 36 min).
# make reproduce EXP=maml_navigation2d
recipe:
  ship: maml/Navigation2D-v0_1
Navigation2D-v0:
  n_timesteps: !!float 2.4e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # One Navigation2DVecEnv slot per (task, episode), the env's declared batched VecEnv.
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  fast_lr: 0.1
  max_kl: 0.01
  cg_subsample: 0.2
  # The products in bfloat16 where the CPU multiplies it natively (AMX-BF16, AVX-512 BF16) and in float32
  # elsewhere, where bfloat16 is 3-5x slower (sb3_maml.maml.curvature_dtype; docs/misc/benchmarks.md).
  curvature_dtype: "auto"
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 300
