# A2C hyperparameters for train.py, keyed by env id (rl-zoo3 style; see ppo.yml for the extra keys).
TetherDeploy-v0:
  n_timesteps: 200000
  n_envs: 8
  policy: MlpPolicy
  normalize: true
  n_steps: 16
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 7.0e-4
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
  env_kwargs:
    randomize: {l_km: 0.1, ldot_km_per_min: 0.3, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 5}
  eval_env_kwargs: {}

TetherRetrieve-v0:
  n_timesteps: 300000
  n_envs: 8
  policy: MlpPolicy
  normalize: true
  n_steps: 16
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 7.0e-4
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
  env_kwargs:
    control_interval_min: 0.5
    randomize: {l_km: 10, theta_deg: 5, phi_deg: 5}
  eval_env_kwargs: {}
