# MAML on Meta-World ML1 reach-v3 at garage's MAML-TRPO ML1 settings (garage's maml_trpo_metaworld_ml1
# examples): 20 tasks x 10 episodes x 500 steps, 2x100 tanh, inner step 1e-4 (garage's inner_lr), one
# inner step, max_kl 0.01, gamma 0.99, gae_lambda 1.0, 300 meta-iterations (each at most
# 2 x 20 x 10 x 500 = 200,000 transitions).
# make reproduce EXP=maml_ml1_reach
MetaWorldML1-v0:
  n_timesteps: !!float 6e7
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[]), activation_fn=nn.Tanh)"
  n_envs: 10
  meta_batch_size: 20
  fast_batch_size: 10
  num_inner_steps: 1
  fast_lr: !!float 1e-4
  gamma: 0.99
  gae_lambda: 1.0
  max_kl: 0.01
  callback:
    - sb3_maml.StopAfterMetaIterations:
        max_meta_iterations: 300
  env_kwargs:
    task_name: "reach-v3"
