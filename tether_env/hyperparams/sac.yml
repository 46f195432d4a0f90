# SAC hyperparameters for train.py, keyed by env id (rl-zoo3 style; see ppo.yml for the extra keys).
TetherDeploy-v0:
  n_timesteps: 100000
  n_envs: 4
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  residual_scale: 0.3
  residual_base: rate_tracking
  obs_features: true
  val_freq: 10000
  learning_rate: 3.0e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.999
  tau: 0.005
  train_freq: 8
  gradient_steps: 2
  ent_coef: auto
  target_entropy: -3.0
  policy_kwargs: "dict(net_arch=[128, 128], log_std_init=-3.0)"
  env_kwargs:
    l0_range_km: [0.5, 5.0]
    lm_range_km: [20.0, 150.0]
    randomize: {l_km: 0.05, ldot_km_per_min: 0.3, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 5}
  eval_env_kwargs: {}

TetherRetrieve-v0:
  n_timesteps: 100000
  n_envs: 4
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  residual_scale: 0.3
  residual_base: rate_tracking
  obs_features: true
  val_freq: 10000
  learning_rate: 3.0e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.999
  tau: 0.005
  train_freq: 8
  gradient_steps: 2
  ent_coef: auto
  target_entropy: -3.0
  policy_kwargs: "dict(net_arch=[128, 128], log_std_init=-3.0)"
  env_kwargs:
    l0_range_km: [20.0, 150.0]
    lm_range_km: [0.5, 5.0]
    randomize: {l_km: 2.0, ldot_km_per_min: 0.05, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 0.5}
  eval_env_kwargs: {}
