# CAVIA (Zintgraf et al. 2019, "Fast Context Adaptation via Meta-Learning") on HalfCheetahDir-v0:
# maml_halfcheetah_dir.yml with the inner step on a context of 50 numbers joined to the policy's input,
# 0 for every task; the outer step is the same TRPO through that step, on the network only. The inner step
# size is 1000, not the CAVIA paper's 10 for its MuJoCo tasks: at 10, 60 meta-iterations lifted nothing
# (its step barely moved the actions: python investigations/inner_step_reach.py), and of two short pilots
# (docs/reference_halfcheetah_dir_cavia_step_sizes.txt) only 1000's step lifted the return. Scored at 150 meta-iterations beside MAML's and
# ANIL's curves (a checkpoint every 10 iterations: ZOO_FLAGS="--save-freq 3200000"); the budget is MAML's 500.
# make reproduce EXP=maml_halfcheetah_dir_cavia RANKS=2
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: maml/HalfCheetahDir-v0_3
HalfCheetahDir-v0:
  n_timesteps: !!float 1.6e8
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # fast_batch_size envs in SB3's DummyVecEnv: the MuJoCo envs have no batched VecEnv.
  n_envs: 20
  meta_batch_size: 40
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 1000.0
  adapted_params: "context"
  context_size: 50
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
