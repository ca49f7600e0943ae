# RL² (Duan et al. 2016) on CarmlNavDynamics-v0 (the car steers and drives by hidden parameters):
# sb3-contrib's RecurrentPPO on trials of K = 5 episodes of one task (sb3_maml.TrialVecEnv on the batched
# CarmlNavVecEnv: the observation gains the previous action, the previous reward and an inner-episode-done
# flag; the LSTM state spans one task's 5 episodes and restarts with the next). Scored on the 5th episode
# of a trial on each held-out task, so it has 4 episodes of experience where MAML has 20. ppo.yml's network
# and PPO settings, an LSTM of 64 between the features and both heads, for 6e6 transitions (RecurrentPPO
# trains at about a third of PPO's speed). make reproduce EXP=ppo_lstm_dynamics
CarmlNavDynamics-v0:
  n_timesteps: !!float 6e6
  policy: "MlpLstmPolicy"
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=nn.ReLU, log_std_init=-0.5, lstm_hidden_size=64)"
  n_envs: 400
  n_steps: 150
  batch_size: 6000
  n_epochs: 5
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vec_env_wrapper:
    - sb3_maml.TrialVecEnv:
        episodes_per_trial: 5
  env_kwargs:
    normalize_obs: true
    relative_goal: true
    collision_penalty: 100.0
# What make reads of this recipe (rl_zoo3 reads only the env's key): rl_zoo3's algorithm name, and where
# make ship puts the run.
recipe:
  algo: ppo_lstm
  ship: ppo_lstm/CarmlNavDynamics-v0_1
