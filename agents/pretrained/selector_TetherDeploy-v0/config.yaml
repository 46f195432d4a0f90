algo: selector
env_id: TetherDeploy-v0
seed: 0
n_timesteps: 0
n_envs: 1
policy: MlpPolicy
normalize: false
env_kwargs: {}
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
hyperparams: {}
device: cpu
torch_threads: 1
verbose: 0
progress: true
plots: true
tensorboard_log: null
selector_fit:
  seed: 0
  episodes: 6000
  paper_starts: 600
  data_seeds:
  - 10000000
  - 10050000
  hidden:
  - 64
  - 64
  steps: 6000
  check_every: 500
  lr: 0.001
  batch_size: 256
  best_step: 3000
  validation_score: 77.78630136986301
  validation_success: 0.9863013698630136
  law_validation_score: 89.56986301369864
  law_validation_success: 0.9726027397260274
  gain_sets: 5
