# MAML on CarmlNavHiddenGoal-v0 (the goal is hidden: obs[132:135] are 0, the reward still depends on it), so
# the 20 episodes of the inner step are the only way to learn where the goal is: the row of the family's
# comparison that meta-learning exists for (docs/misc/hidden_tasks.md). maml.yml's settings (the paper's 20 tasks x 20
# trajectories, 2x100 ReLU, second order, policy-gradient inner step, TRPO outer step) for 150
# meta-iterations (n_timesteps = 150 x 240,000, the most they can step). On an AMD EPYC with AVX2 a
# meta-iteration took 29 s with the bfloat16 products this recipe set before (about 75 min); "auto" keeps
# float32 there, about 9.5 s (benchmarks/meta_iteration.py at CarmlNav's scale), so about 25 min.
# make reproduce EXP=maml_hidden_goal
CarmlNavHiddenGoal-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 0.05
  gamma: 0.99
  gae_lambda: 0.95
  baseline: "linear"
  max_kl: 0.05
  cg_iters: 10
  cg_damping: !!float 1e-5
  ls_max_steps: 15
  ls_backtrack_ratio: 0.8
  first_order: false
  cg_subsample: 0.2
  # The products in bfloat16 where the CPU multiplies it natively (AMX-BF16, AVX-512 BF16) and in float32
  # elsewhere, where bfloat16 is 3-5x slower (sb3_maml.maml.curvature_dtype; docs/misc/benchmarks.md).
  curvature_dtype: "auto"
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 150
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: maml/CarmlNavHiddenGoal-v0_1
