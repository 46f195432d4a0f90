# SAC hyperparameters for train.py, keyed by env id (rl-zoo3 style; see ppo.yml for the extra keys).
TetherDeploy-v0:
  n_timesteps: 50000
  n_envs: 4
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  learning_rate: 3.0e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.995
  tau: 0.005
  train_freq: 4
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[128, 128])"
  env_kwargs:
    randomize: {l_km: 0.1, ldot_km_per_min: 0.3, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 5}
  eval_env_kwargs: {}

TetherRetrieve-v0:
  n_timesteps: 50000
  n_envs: 4
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  learning_rate: 3.0e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.995
  tau: 0.005
  train_freq: 4
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[128, 128])"
  env_kwargs:
    control_interval_min: 0.5
    randomize: {l_km: 10, theta_deg: 5, phi_deg: 5}
  eval_env_kwargs: {}
