algo: ppo
env_id: TetherDeploy-v0
seed: 0
n_timesteps: 600000
n_envs: 16
policy: MlpPolicy
normalize: true
env_kwargs:
  l0_range_km:
  - 0.5
  - 5.0
  lm_range_km:
  - 20.0
  - 150.0
  randomize:
    l_km: 0.05
    ldot_km_per_min: 0.3
    theta_deg: 5
    thetadot_deg_per_min: 0.5
    phi_deg: 5
    phidot_deg_per_min: 5
eval_env_kwargs: {}
checkpoint_freq: 50000
eval_episodes: 10
eval_seed: 12345
eval_sets:
- paper
- randomized
- missions
eval_missions: 40
eval_mission_seed: 54321
hyperparams:
  n_steps: 256
  batch_size: 512
  gamma: 0.999
  gae_lambda: 0.98
  n_epochs: 10
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -1.5
residual_scale: 0.8
residual_base: rate_tracking
residual_units: law
obs_features: true
val_freq: 50000
device: cpu
torch_threads: 1
verbose: 0
progress: false
plots: true
tensorboard_log: null
obs_dim: 11
vec_env: tether_env.sb3.TetherSB3VecEnv
es_finetuned:
  from: runs/ppo_deploy_v5/seed0
  seed: 0
  generations: 20
  popsize: 10
  sigma0: 0.02
  n_missions: 40
  n_paper_starts: 8
  train_seed: 4000
  best_generation: 16
  validation_score: 93.82739726027398
  validation_success: 0.9863013698630136
  parameters: 65
