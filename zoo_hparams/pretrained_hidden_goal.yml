# The MAML paper's "pretrained" baseline on CarmlNavHiddenGoal-v0: pretrained.yml's multi-task TRPO (no inner
# step, the value-net baseline) on the family's training tasks, fine-tuned at test time with MAML's inner
# step (python -m carml_tools.evaluate, steps 0 and 1). 300 iterations: the same sampling rounds, so the
# same transition bound, as maml_hidden_goal.yml's 150 (which samples twice per iteration).
# make reproduce EXP=pretrained_hidden_goal
CarmlNavHiddenGoal-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 0
  fast_lr: 0.05
  gamma: 0.99
  gae_lambda: 0.95
  baseline: "value_net"
  max_kl: 0.05
  cg_iters: 10
  cg_damping: !!float 1e-5
  ls_max_steps: 15
  ls_backtrack_ratio: 0.8
  cg_subsample: 0.2
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 300
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: pretrained/CarmlNavHiddenGoal-v0_1
