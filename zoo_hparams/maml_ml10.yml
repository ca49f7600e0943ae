# MAML on Meta-World ML10 (ten train skills, five held-out test skills) at garage's MAML-TRPO ML10 settings
# (garage's maml_trpo_metaworld_ml10 example): 20 tasks x 10 episodes x 500 steps, 2x128 tanh, inner step
# 1e-4 (garage's inner_lr), one inner step, max_kl 0.01, gamma 0.99, gae_lambda 1.0, 2000 meta-iterations
# (each at most 2 x 20 x 10 x 500 = 200,000 transitions). Each sub-env keeps one Meta-World env per skill
# it has met (about 23 MB each: 10 sub-envs x 10 train skills ~ 2.3 GB per process; meta-testing adds
# the 5 test skills).
# make reproduce EXP=maml_ml10
MetaWorldML10-v0:
  n_timesteps: !!float 4e8
  policy: "MlpPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[]), activation_fn=nn.Tanh)"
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
        max_meta_iterations: 2000
