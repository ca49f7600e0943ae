# MAML on HalfCheetahDir-v0 at the MAML paper's settings (Finn et al. 2017, Sec. 5.3 and appendix; as
# pytorch-maml-rl's halfcheetah-dir config): 40 tasks x 20 episodes x 200 steps, 2x100 ReLU, fast_lr 0.1,
# one inner step, TRPO max_kl 0.01, second order, 500 meta-iterations (each counts at most
# 2 x 40 x 20 x 200 = 320,000 transitions). Its cost per meta-iteration is that of HalfCheetahVel-v0:
# the same env, another reward (docs/guide/meta_rl_benchmarks.md).
# make reproduce EXP=maml_halfcheetah_dir RANKS=2 (split across sittings as HalfCheetahVel's:
# docs/guide/meta_rl_benchmarks.md)
# The full run on AMD EPYC, 2 ranks of one thread: 2.86 h in 2 sittings (17-22 s per meta-iteration).
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: maml/HalfCheetahDir-v0_1
HalfCheetahDir-v0:
  n_timesteps: !!float 1.6e8
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # fast_batch_size envs in SB3's DummyVecEnv: the MuJoCo envs have no batched VecEnv.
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
