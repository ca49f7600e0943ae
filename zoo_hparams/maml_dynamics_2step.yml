# MAML on CarmlNavDynamics-v0 trained with two inner steps, continued from the shipped maml_dynamics.yml
# agent (150 meta-iterations with one step): the lever tried next for issue 18's targets, since on this
# family the evaluation's fine-tuning steps add up (7.0 / 9.0 / 11.6 % after 1 / 2 / 3 steps) and a
# meta-policy trained through two steps is optimised for what the second step finds. maml_dynamics.yml's
# settings otherwise, for 60 more meta-iterations (each samples 3 rounds of 20 tasks x 20 episodes instead
# of 2: 1.7x the time per meta-iteration, measured over the run). The control, the same 60
# meta-iterations with one step:
# make reproduce EXP=maml_dynamics_2step ZOO_FLAGS="--hyperparams num_inner_steps:1 -f logs/maml_dynamics_1step
#   -tb runs/maml_dynamics_1step"
# Measured, it did no better than the control: 1.0 -> 8.8 / 11.0 / 13.0 % after 1 / 2 / 3 steps against
# 1.0 -> 9.0 / 12.4 / 11.8 % (42.1 against 25.1 min; docs/misc/hidden_tasks.md), so it is not shipped.
# make reproduce EXP=maml_dynamics_2step   (adds -i with the recipe's init below; INIT=... overrides it)
CarmlNavDynamics-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  # Ignored under -i: the network is the initial zip's (maml_dynamics.yml's 2x100 ReLU).
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 2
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
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 60
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): the agent it starts from
# (rl_zoo3's -i; INIT=... overrides it).
recipe:
  init: trained_agents/maml/CarmlNavDynamics-v0_1/CarmlNavDynamics-v0.zip
