# Recommended MAML on CarmlNav's default reward (progress toward the goal, collision penalty, goal bonus;
# see carml_envs.rewards): the paper's MAML structure (20 tasks x 20 trajectories, 2x100 ReLU, second
# order, policy-gradient inner step, TRPO outer step) with a random start per task, for 400
# meta-iterations (n_timesteps = 400 x 240,000, the most transitions one meta-iteration can step, and the
# callback that stops at exactly 400). What differs from the paper's settings, and why (docs/misc/results.md):
# - log_std_init -0.5 (action std 0.61, not SB3's 1 on actions in [-1, 1]); fast_lr 0.05, since the
#   inner gradient of a Gaussian mean scales with 1 / std^2 (0.05 / 0.61^2 ~ 0.1 / 1^2: the same step);
# - max_kl 0.05 and GAE lambda 0.95 (lower-variance advantages over a 300-step horizon);
# - the conjugate gradient's curvature on 20 % of the episodes, in bfloat16 where the CPU multiplies it
#   natively (2x faster there, same curves), else float32.
# Wall time, estimated from benchmarks/meta_iteration.py's meta-iteration at initialization (400 x its
# seconds): about 45 min on an Intel CPU with AMX (bfloat16), about 1 h on an AMD EPYC with AVX2 (float32,
# where bfloat16 would take 3.3 h); the shipped run's own time is in docs/misc/results.md.
# python -m carml_tools.zoo train --algo maml --env CarmlNav-v0 --conf-file zoo_hparams/maml.yml
CarmlNav-v0:
  n_timesteps: !!float 9.6e7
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
  # The linear baseline (MAML's): with baseline "value_net" (a shared 2x100 critic, as pretrained.yml uses)
  # the same recipe reached 59 % after adaptation on the held-out layouts, not 66 % (docs/misc/results.md).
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
  # Ends the run at exactly 400 meta-iterations when episodes are shorter than the horizon.
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 400
  # Goal in the robot's frame and fixed scaling: from world-frame coordinates an MLP must first learn the
  # bearing to the goal (TD3, no obstacles, 30k steps: 0% of goals reached without, 100% with).
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    # A crash costs 4 m of progress, not 1 m (the default 25): under the default, steering straight at
    # the goal blind to obstacles (82 % crashes) out-earns standing still by 71 (docs/guide/carmlnav.md, reward table),
    # and MAML's stochastic policy learned exactly that (40-70 % collisions, success stalled at 0.3).
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: maml/CarmlNav-v0_1
