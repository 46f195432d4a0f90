# PPO hyperparameters for train.py, keyed by env id (rl-zoo3 style).
# Keys besides the SB3 PPO kwargs:
#   n_timesteps      default --timesteps (sized so a run takes a few minutes on 2 CPU cores)
#   n_envs           default --n-envs
#   policy           MlpPolicy
#   normalize        VecNormalize: true/false or a dict of VecNormalize kwargs
#   env_kwargs       training env kwargs (--env-kwargs are merged over these)
#   eval_env_kwargs  the comparison env, for both policies (default: env_kwargs without randomize)
#   residual_scale   the policy acts as a residual on a base law:
#                    T_hat = T_base + residual_scale * U * a, U per residual_units
#   residual_base    that law: mission_function (default), length_rate or rate_tracking
#   residual_units   equilibrium (3 Lambda, default) or law (the law's applied tension, >= 3 Lambda)
#   residual_finish  a length ratio g >= 1: the residual is off once l < g lm retrieving (l > lm/g
#                    deploying), so the base law flies the finish (absent: off)
#   val_freq         steps between validations on training-seed missions (2000..); the saved
#                    model is the best-validated one, the start (the base law) included
#   equilibrium_scale  the policy acts in units of the local equilibrium tension:
#                    T_hat = 3 Lambda (1 + equilibrium_scale * a)
#   checkpoint_freq, eval_episodes, action_noise_std (off-policy only)
# residual_scale / equilibrium_scale are part of the policy (agents.action_map.ResidualMixer), not of
# the env: the comparison env is the plain TetherDeploy-v0 / TetherRetrieve-v0.

# Both envs train on the mission distribution (l0, lm drawn log-uniformly at each reset)
# with randomized starts, as a small residual on the tuned rate-tracking law
# (agents/rate_tracking.py): T_hat = T_rate_tracking + residual_scale * 3 Lambda * a. The
# comparison runs every policy in the same envs (0.1-min hold; paper case, randomized set,
# mission set: agents/evaluation/sets.py).
TetherDeploy-v0:
  n_timesteps: 300000
  n_envs: 16
  policy: MlpPolicy
  normalize: true
  residual_scale: 0.8
  residual_base: rate_tracking
  residual_units: law
  obs_features: true
  val_freq: 50000
  n_steps: 256
  batch_size: 512
  gamma: 0.999
  gae_lambda: 0.98
  n_epochs: 10
  learning_rate: 3.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.5)"
  env_kwargs:
    l0_range_km: [0.5, 5.0]
    lm_range_km: [20.0, 150.0]
    randomize: {l_km: 0.05, ldot_km_per_min: 0.3, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 5}
  eval_env_kwargs: {}

TetherRetrieve-v0:
  # No PPO steps by default: on retrieval PPO's updates do not beat the law, and the ES stage below
  # gains less from PPO's weights than from the network's initialisation (docs/findings.md). The
  # main job is the ES stage on the freshly initialised residual; --timesteps N trains PPO first.
  n_timesteps: 0
  n_envs: 16
  policy: MlpPolicy
  normalize: true
  residual_scale: 0.3
  residual_base: rate_tracking
  obs_features: true
  val_freq: 50000
  n_steps: 256
  batch_size: 512
  gamma: 0.999
  gae_lambda: 0.98
  n_epochs: 5
  learning_rate: 1.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"
  env_kwargs:
    l0_range_km: [20.0, 150.0]
    lm_range_km: [0.5, 5.0]
    randomize: {l_km: 2.0, ldot_km_per_min: 0.05, theta_deg: 5, thetadot_deg_per_min: 0.5, phi_deg: 5, phidot_deg_per_min: 0.5}
  eval_env_kwargs: {}
  # The comparison's mission set: 200 missions, so that the verdict's paired CI resolves a few minutes.
  eval_missions: 200
  # Second stage (the main job's): CMA-ES on the output layer of the kept weights, into <out>/es
  # (agents/harness/es.py).
  es_finetune: {generations: 15, popsize: 10, sigma0: 0.02, missions: 200, paper_starts: 8, validation_missions: 200}
