algo: ppo
env_id: TetherDeploy-v0
seed: 0
n_timesteps: 1500000
n_envs: 4
policy: MlpPolicy
normalize: true
env_kwargs:
  randomize:
    l_km: 0.1
    ldot_km_per_min: 0.3
    theta_deg: 5
    thetadot_deg_per_min: 0.5
    phi_deg: 5
    phidot_deg_per_min: 5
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
residual_scale: 1.0
vec_env: tether_env.sb3.make_vec_env
