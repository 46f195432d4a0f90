# PPO hyperparameters for train.py, keyed by env id (rl-zoo3 style).
# Keys besides the SB3 PPO kwargs: n_timesteps, n_envs, policy, normalize (VecNormalize),
# env_kwargs (training env), eval_env_kwargs (the comparison env; default = env_kwargs without
# randomize), checkpoint_freq, eval_episodes. n_timesteps is the quick default (a few minutes
# on 2 CPU cores); the shipped models' commands pass a larger --timesteps.
TetherDeploy-v0:
  n_timesteps: 200000
  n_envs: 4
  policy: MlpPolicy
  normalize: true
  n_steps: 512
  batch_size: 256
  gamma: 0.995
  gae_lambda: 0.95
  n_epochs: 10
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
  env_kwargs:
    randomize: {l_km: 0.1, ldot_km_per_min: 0.3, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 5}
  eval_env_kwargs: {}

TetherRetrieve-v0:
  n_timesteps: 300000
  n_envs: 8
  policy: MlpPolicy
  normalize: true
  n_steps: 512
  batch_size: 256
  gamma: 0.995
  gae_lambda: 0.95
  n_epochs: 10
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
  # Train with a 0.5-min hold (shorter episodes, easier credit assignment) on randomized starts;
  # the comparison runs both policies in the default env (0.1-min hold, paper's dynamics).
  env_kwargs:
    control_interval_min: 0.5
    randomize: {l_km: 10, theta_deg: 5, phi_deg: 5}
  eval_env_kwargs: {}
