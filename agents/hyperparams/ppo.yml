# PPO hyper-parameters per environment, in rl-zoo3's format (one entry per env id; keys as in
# rl_zoo3/hyperparams/ppo.yml). Why these values: docs/training.md, "Hyper-parameters".
RegenBraking-v0: &regen-ppo
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  initial_action: 0.0   # a fresh model starts at no regen (the symmetric box's 0 is half of peak)
  n_envs: 32            # one batched native vector env: 32 envs cost about what 1 does in Python overhead
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_steps: 128          # 32 x 128 = 4096 transitions per update (6.4 s of driving per env at 0.05 s)
  batch_size: 512
  n_epochs: 10
  gamma: 0.99           # a horizon of ~100 control periods (5 s at 0.05 s): one braking event
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, ortho_init=True, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

RegenBrakingBEV-v0:
  <<: *regen-ppo
