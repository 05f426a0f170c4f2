# TQC (sb3-contrib) hyper-parameters per environment (rl-zoo3 format). Why: docs/training.md.
RegenBraking-v0: &regen-tqc
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  initial_action: 0.0   # a fresh model starts at no regen (the symmetric box's 0 is half of peak)
  n_envs: 4
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  top_quantiles_to_drop_per_net: 2
  policy_kwargs: "dict(net_arch=[64, 64], n_critics=2, n_quantiles=25)"

RegenBrakingBEV-v0:
  <<: *regen-tqc
