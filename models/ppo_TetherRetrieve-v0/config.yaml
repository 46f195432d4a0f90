algo: ppo
env_id: TetherRetrieve-v0
seed: 0
n_timesteps: 1500000
n_envs: 8
policy: MlpPolicy
normalize: true
env_kwargs:
  control_interval_min: 0.5
  a2: 10
  randomize:
    l_km: 10
    ldot_km_per_min: 0.05
    theta_deg: 5
    thetadot_deg_per_min: 0.5
    phi_deg: 5
    phidot_deg_per_min: 0.5
eval_env_kwargs: {}
checkpoint_freq: 200000
eval_episodes: 10
hyperparams:
  n_steps: 512
  batch_size: 256
  gamma: 0.999
  gae_lambda: 0.98
  n_epochs: 10
  learning_rate: 0.0001
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -2.0
residual_scale: 0.2
residual_base: length_rate
equilibrium_scale: 1.5
obs_features: true
vec_env: tether_env.sb3.make_vec_env
