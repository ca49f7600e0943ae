# The MAML paper's "pretrained" baseline (Finn et al. 2017, Sec. 5.3): the same network and the same TRPO
# outer step as zoo_hparams/maml.yml, trained on the task distribution with no inner step
# (num_inner_steps: 0, so each iteration's 20 x 20 episodes are the meta-policy's own), then fine-tuned on
# a new layout at test time with MAML's inner step on as many episodes (python -m carml_tools.evaluate, steps
# 0 and 1). Same transition budget as maml.yml (9.6e7 counted env steps): an iteration samples once, not
# twice, so 800 iterations.
# python -m carml_tools.zoo train --algo pretrained --env CarmlNav-v0 --conf-file zoo_hparams/pretrained.yml
CarmlNav-v0:
  n_timesteps: !!float 9.6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 0
  # The inner step used at test time (the same as maml.yml's).
  fast_lr: 0.05
  gamma: 0.99
  gae_lambda: 0.95
  # A 2x100 value net shared by all tasks (the policy's vf head, as PPO's critic) in place of the
  # per-task linear baseline, which cannot represent a value that hinges on the nearest obstacle.
  baseline: "value_net"
  max_kl: 0.05
  cg_iters: 10
  cg_damping: !!float 1e-5
  ls_max_steps: 15
  ls_backtrack_ratio: 0.8
  cg_subsample: 0.2
  # The products in bfloat16 where the CPU multiplies it natively (AMX-BF16, AVX-512 BF16) and in float32
  # elsewhere, where bfloat16 is 3-5x slower (sb3_maml.maml.curvature_dtype; docs/misc/benchmarks.md).
  curvature_dtype: "auto"
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 800
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    # A crash costs 4 m of progress, not 1 m (the default 25): under the default, steering straight at
    # the goal blind to obstacles (82 % crashes) out-earns standing still by 71 (docs/guide/carmlnav.md, reward table),
    # and MAML's stochastic policy learned exactly that (40-70 % collisions, success stalled at 0.3).
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pretrained/CarmlNav-v0_1
