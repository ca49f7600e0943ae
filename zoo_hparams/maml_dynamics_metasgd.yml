# Meta-SGD (Li et al. 2017) on CarmlNavDynamics-v0: maml_dynamics.yml's settings with one learned inner step
# size per actor parameter (starting at fast_lr 0.05, one Adam step of 0.01 on their logarithms after each
# TRPO step, the setting that halved the meta-iterations to the plateau on CarmlNav-v0: docs/misc/results.md).
# The lever tried for issue 18's targets on this family (the fixed step of maml_dynamics.yml buys 5-6 points
# of success per inner step). Measured, it did worse: 1.0 -> 2.8 % after one step against maml_dynamics.yml's
# 1.0 -> 7.0 % (docs/misc/hidden_tasks.md), so it is not shipped. make reproduce EXP=maml_dynamics_metasgd
CarmlNavDynamics-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 0.05
  learn_fast_lr: true
  fast_lr_learning_rate: 0.01
  gamma: 0.99
  gae_lambda: 0.95
  baseline: "linear"
  max_kl: 0.05
  cg_iters: 10
  cg_damping: !!float 1e-5
  ls_max_steps: 15
  ls_backtrack_ratio: 0.8
  first_order: false
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 150
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
