# MAML on HalfCheetahVel-v0 at the MAML paper's settings (Finn et al. 2017, Sec. 5.3 and appendix; as
# pytorch-maml-rl's halfcheetah-vel config): 40 tasks x 20 episodes x 200 steps, 2x100 ReLU, fast_lr 0.1,
# one inner step, TRPO max_kl 0.01, second order, 500 meta-iterations (each counts at most
# 2 x 40 x 20 x 200 = 320,000 transitions). Measured here: 31 s per meta-iteration on one core, 21 s on
# 2 ranks (torchrun) early in the run; all 500 on 2 ranks took 3.08 h (22 s each on average, the later
# ones slower: docs/guide/meta_rl_benchmarks.md).
# make reproduce EXP=maml_halfcheetah_vel RANKS=2 (1.47x faster; split across sittings:
# docs/guide/meta_rl_benchmarks.md)
recipe:
  ship: maml/HalfCheetahVel-v0_1
HalfCheetahVel-v0:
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
