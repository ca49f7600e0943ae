# MAML-1 of the CARML paper: R1 without the +200 goal bonus (zones 0.25 / 0.75 m), random start per task.
# Paper: at most 200 meta-iterations of 20 tasks x 20 trajectories of at most 300 steps, 2x100 ReLU policy
# with tanh output, second order (no first-order approximation), policy-gradient inner step, TRPO outer step.
# Budget: rl_zoo3 counts env transitions, and one meta-iteration steps at most
# 20 tasks x 20 episodes x 300 steps x 2 (pre- and post-adaptation) = 240,000 transitions, so
# n_timesteps = 200 x 240,000 = 4.8e7 is the budget of 200 full-length meta-iterations.
# python -m carml_tools.zoo train --algo maml --env CarmlNav-v0 --conf-file zoo_hparams/maml_exp1.yml
CarmlNav-v0:
  n_timesteps: !!float 4.8e7
  policy: "MlpPolicy"
  # 2x100 ReLU actor, tanh on the action mean (MAMLPolicy); no value net: MAML fits a linear baseline.
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.ReLU)"
  # One CarmlNavVecEnv slot per (task, episode): a meta-batch is sampled in one batched round.
  n_envs: 400
  meta_batch_size: 20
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
  # Ends the run at exactly 200 meta-iterations when episodes are shorter than the horizon.
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 200
  env_kwargs:
    reward: "r1"
    goal_bonus: 0.0
    critical_radius: 0.25
    safety_radius: 0.75
