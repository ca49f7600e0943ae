# CAVIA on CarmlNavDynamics-v0: maml_dynamics.yml (the outer step that lifted this family most: MAML 1 -> 7 %
# after one step against ProMP's 0 -> 2 %, docs/evaluation_dynamics.md) with the inner step on a context of
# 5 numbers joined to the policy's input (the car hides 3), 0 for every task, at step size 0.5 (the CAVIA
# reference code's 1.0 on 2-D navigation, whose policy has std 1, here for std 0.61); the outer step moves
# the network only. make reproduce EXP=maml_dynamics_cavia
CarmlNavDynamics-v0:
  n_timesteps: !!float 3.6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU, log_std_init=-0.5)"
  n_envs: 400
  meta_batch_size: 20
  fast_batch_size: 20
  num_inner_steps: 1
  fast_lr: 0.5
  adapted_params: "context"
  context_size: 5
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
# What make reads of this recipe (rl_zoo3 reads only the env's key): where make ship puts the run.
recipe:
  ship: maml/CarmlNavDynamics-v0_2
