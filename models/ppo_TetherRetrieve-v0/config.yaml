algo: ppo
env_id: TetherRetrieve-v0
seed: 5
n_timesteps: 3000000
n_envs: 8
policy: MlpPolicy
normalize: true
env_kwargs:
  control_interval_min: 0.25
  randomize:
    l_km: 10
    theta_deg: 5
    phi_deg: 5
  a2: 50
eval_env_kwargs: {}
checkpoint_freq: 100000
eval_episodes: 10
hyperparams:
  n_steps: 512
  batch_size: 256
  gamma: 0.995
  gae_lambda: 0.95
  n_epochs: 10
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -1.0
equilibrium_scale: 1.5
obs_features: true
vec_env: tether_env.sb3.make_vec_env
