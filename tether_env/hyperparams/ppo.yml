# PPO hyperparameters for train.py, keyed by env id (rl-zoo3 style).
# Keys besides the SB3 PPO kwargs:
#   n_timesteps      default --timesteps (sized so a run takes a few minutes on 2 CPU cores)
#   n_envs           default --n-envs
#   policy           MlpPolicy
#   normalize        VecNormalize: true/false or a dict of VecNormalize kwargs
#   env_kwargs       training env kwargs (--env-kwargs are merged over these)
#   eval_env_kwargs  the comparison env, for both policies (default: env_kwargs without randomize)
#   residual_scale   the policy acts as a residual on a base law:
#                    T_hat = T_base + residual_scale * 3 Lambda * a
#   residual_base    that law: mission_function (default) or length_rate
#   equilibrium_scale  the policy acts in units of the local equilibrium tension:
#                    T_hat = 3 Lambda (1 + equilibrium_scale * a)
#   checkpoint_freq, eval_episodes, action_noise_std (off-policy only)
# residual_scale / equilibrium_scale are part of the policy (agents.learned.ResidualMixer), not of
# the env: the comparison env is the plain TetherDeploy-v0 / TetherRetrieve-v0.

TetherDeploy-v0:
  n_timesteps: 300000
  n_envs: 4
  policy: MlpPolicy
  normalize: true
  residual_scale: 1.0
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
  n_timesteps: 400000
  n_envs: 8
  policy: MlpPolicy
  normalize: true
  # A residual on the damped length-rate reference (agents/length_rate.py):
  # T_hat = T_ref + 0.2 * 3 Lambda * a.
  residual_scale: 0.2
  residual_base: length_rate
  obs_features: true
  n_steps: 512
  batch_size: 256
  # A long horizon: the success bonus comes ~250 min in (500 steps of 0.5 min); with
  # gamma = 0.995 PPO drifted away from the base law.
  gamma: 0.999
  gae_lambda: 0.98
  n_epochs: 10
  learning_rate: 1.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"
  # Training env: a 0.5-min hold (shorter episodes) and randomized starts like the evaluation's.
  # The comparison runs all policies in the default env (0.1-min hold).
  env_kwargs:
    control_interval_min: 0.5
    randomize: {l_km: 10, ldot_km_per_min: 0.05, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 0.5}
  eval_env_kwargs: {}
