# MAML started from the shipped pretrained baseline (multi-task TRPO with the value net, 92 % held out)
# with Meta-SGD's per-parameter inner step sizes, starting small (fast_lr 0.002, the size that cost the
# pretrained agent least: docs/misc/results.md), for 150 meta-iterations. Otherwise maml.yml's settings. It asks
# whether MAML, given a policy that already crosses the layouts, learns an adaptation that adds to it.
# Wall time, estimated as 150 x benchmarks/meta_iteration.py's meta-iteration: about 16 min on an Intel
# CPU with AMX (bfloat16), about 25 min on an AMD EPYC with AVX2 (float32); longer episodes than a fresh
# policy's make it more (the shipped run's time: docs/misc/results.md).
# make reproduce EXP=maml_warm   (adds -i with the recipe's init below; INIT=... overrides it)
CarmlNav-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  # Ignored under -i: the network (and its unused 2x100 value head) is the pretrained zip's.
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  # One CarmlNavVecEnv slot per (task, episode): a meta-batch is sampled in one batched round.
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  # Meta-SGD: one step size per actor parameter, from 0.002, Adam on their logs (docs/modules/maml.md).
  fast_lr: 0.002
  learn_fast_lr: true
  fast_lr_learning_rate: 0.01
  gamma: 0.99
  gae_lambda: 0.95
  # The linear baseline, as maml.yml.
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
  # Ends the run at exactly 150 meta-iterations (n_timesteps = 150 x 240,000 is the most they can step).
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 150
  # The pretrained run's env settings (maml.yml's).
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): the agent it starts from
# (rl_zoo3's -i; INIT=... overrides it) and where make ship puts the run.
recipe:
  init: trained_agents/pretrained/CarmlNav-v0_1/CarmlNav-v0.zip
  ship: maml/CarmlNav-v0_2
