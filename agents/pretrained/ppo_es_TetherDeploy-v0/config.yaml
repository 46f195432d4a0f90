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
residual_base_gains:
  gains: {c: 1.6372629713542022, taper: 14.334617710599757, k_theta: 0.9760449371497173, k_dtheta: 1.163622588979346, g_phi: 0.10827595747680038,
    eps: 0.012483271389228539, u_max: 6.2778475492049735, k_d: 30.59340903379076, phi_fade: 0.7545858877486149, brake_frac: 0.0,
    kp: 2.0192056005011034, gate_s0: 0.08306121266850641, gate_w: 0.2634135971904091, gate_dth: 0.06327299998627067, phi_a0: 0.0,
    hold_frac: 0.59540104083191, a_hold: 0.37149172927261725}
  score_min: 113.95054574294348
  training_success_rate: 0.8275862068965517
  trials: 403
  missions: 12
  starts: 2
  seed: 1000
  paper_starts: 4
  exact: 1
  objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
  schedule:
  - l0_min_km: 2.0
    gains: {c: 0.05636608622986523, taper: 4.772295605495012, k_theta: 0.2209963995448776, k_dtheta: 0.1534964327690398, g_phi: 0.7571236449302419,
      eps: 0.0002855795014857953, u_max: 2.50669946092244, k_d: 11.88695270918674, phi_fade: 0.28816794825122516, brake_frac: 0.6749667959521891,
      kp: 2.2842701957674265, gate_s0: -0.3887662925277562, gate_w: 0.4942402659054347, gate_dth: -0.056032384589238315, phi_a0: 0.0,
      hold_frac: 0.2601882951222129, a_hold: 0.0865249188502146, phi_off: 0.21269751164666006}
    score_min: 135.2546495830893
    training_success_rate: 0.9166666666666666
    trials: 600
    missions: 24
    starts: 1
    seed: 1000
    paper_starts: 0
    exact: 0
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'Missions with l0 >= 2 km: CMA-ES (600 trials, one study) on 24 missions (l0 in [2, 5] km) x 1 start, from the previous
      entry (0.42 training success) with phi_fade = 0, g_phi = 0.7 and the new phi_off = 0.2 (0.67 at the start). A continuation
      from this best on 40 missions x 1 start with sigma0 = 0.15 (200 trials) found nothing better: 128.4 min at 0.95 success
      there.'
  note: 'Base gains: CMA-ES (403 trials) from the previous tuned gains with the phase terms near off (kp=0.05, hold_frac=0.05),
    on 12 missions x 2 starts + 4 paper starts + the exact start; this study ran before the tuner''s start widths gained the
    mission set''s ldot0 width (0.3 km/min), so its training starts had l_dot0 exact. Two later runs from these gains on 30
    missions with the current widths (150 and 110 trials) found nothing better.'
  regions:
  - l0_km: [0.5, 2.0]
    lm_km: [20.0, 35.0]
    gains: {c: 2.288574717005988, taper: 13.696954058600147, k_theta: 1.1030448710268743, k_dtheta: 0.9238613162750062, g_phi: 0.06529270383277871,
      eps: 0.0018528053000215834, u_max: 5.066913896523094, k_d: 32.16860692926529, phi_fade: 0.831570072417023, brake_frac: 0.226814281989758,
      kp: 3.0439482149371404, gate_s0: -0.08384524131401916, gate_w: 0.17321853785866315, gate_dth: 0.12461612824595836, phi_a0: 0.0,
      hold_frac: 0.6589552608291341, a_hold: 0.3962233922830044, phi_off: 0.0830024703578196}
    score_min: 70.12916666666668
    training_success_rate: 0.9583333333333334
    trials: 300
    missions: 24
    starts: 1
    seed: 1000
    paper_starts: 0
    exact: 0
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'Short deployments from short starts (l0 in [0.5, 2] km, lm in [20, 35] km), where benchmarks/law_headroom.py found
      the shipped schedule slowest: python -m agents.tune_classical --scenario deploy --region 0.5:2,20:35 --missions 24 --starts
      1 --trials 300 --sigma0 0.1 --x0 ''<the base deploy gains>'' (356 s). Training score 111.4 -> 70.1 min. On 40 held-out
      missions of the region (seeds 8000..): 0.90 success at a success-weighted 75.3 min, against 0.90 at 118.4 for the schedule.'
  - l0_km: [2.0, 5.0]
    lm_km: [40.0, 150.0]
    gains: {c: 0.012182059260683442, taper: 3.080598105478452, k_theta: -0.17623964673940673, k_dtheta: 0.06308938182120238,
      g_phi: 0.86289326599628, eps: 8.511958565387937e-05, u_max: 0.9726170266571399, k_d: 14.545895644606944, phi_fade: 0.2654992664464291,
      brake_frac: 0.7530119716582825, kp: 2.4091429292046365, gate_s0: -0.21686542154246202, gate_w: 0.6380607549540349, gate_dth: 0.3191782895913835,
      phi_a0: 0.0, hold_frac: 0.36073056085419114, a_hold: 0.09726464560818317, phi_off: 0.25059175970410935}
    score_min: 113.52916666666665
    training_success_rate: 1.0
    trials: 300
    missions: 24
    starts: 1
    seed: 1000
    paper_starts: 0
    exact: 0
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'Long deployments from long starts (l0 in [2, 5] km, lm in [40, 150] km): python -m agents.tune_classical --scenario
      deploy --region 2:5,40:150 --missions 24 --starts 1 --trials 300 --sigma0 0.1 --x0 ''<the l0 >= 2 km entry>'' (387 s).
      Training score 125.3 -> 113.5 min (success 1.00). On 40 held-out missions of the region (seeds 8200..): 1.00 success
      at 106.5 min, against 1.00 at 129.0 for the schedule; with 2 starts each on 40 more (seeds 8300..), 1.00 at 111.4 against
      1.00 at 123.8.'
  - l0_km: [0.9, 1.1]
    lm_km: [90.0, 110.0]
    gains: {c: 1.3213937839471597, taper: 10.08414815967131, k_theta: 0.30726740162334787, k_dtheta: 0.1312687400038559, g_phi: 0.8102353098486766,
      eps: 0.029110144827920046, u_max: 0.6468263433903316, k_d: 13.628203798994102, phi_fade: 0.8543184824227203, brake_frac: 0.837473568514967,
      kp: 4.5452743802231215, gate_s0: -0.2297826001000557, gate_w: 0.09833703855081564, gate_dth: 0.1308888476982082, phi_a0: 0.0,
      hold_frac: 0.44892095248371566, a_hold: 0.45051938839535055, phi_off: 0.31021707697183504}
    score_min: 40.28775510204082
    training_success_rate: 1.0
    trials: 400
    missions: 8
    starts: 1
    seed: 1000
    paper_starts: 40
    exact: 1
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'The paper''s own deployment mission, +-10 % (l0 in [0.9, 1.1] km, lm in [90, 110] km), tuned in two stages for
      the libration crossing near 40 min. Stage 1, the exact start and 8 randomized paper starts with every episode cut at
      50 min: python -m agents.tune_classical --scenario deploy --missions 0 --paper-starts 8 --exact 1 --deadline-min 50
      --trials 3000 --sigma0 0.25 --popsize 24 --ipop --sampler-seed 2 --x0 ''<the base deploy gains>'' --storage sqlite:///runs/deadline_stage1.db,
      stopped after 1528 trials (704 s): score 135.1 -> 39.2 min, all 9 by 50 min. Stage 2 (the same with --region 0.9:1.1,90:110
      --missions 8 --paper-starts 24 --deadline-min 50 --sigma0 0.1, 800 trials) found 39.56 on its set, but that point scored
      42.30 on this study''s set against the stage-1 point''s 42.10, so this study started from stage 1. This study (full-length
      episodes): --region 0.9:1.1,90:110 --missions 8 --starts 1 --paper-starts 40 --exact 1 --trials 400 --sigma0 0.08 --popsize
      24 --x0 ''<the stage-1 best>'' (805 s): 42.10 -> 40.29. Held out: 40 randomized paper starts (seeds 8700..) 1.00 success
      at 46.9 min against 1.00 at 65.6 for the base gains; 39 missions of the region (seeds 8800..) 1.00 at 45.4 against 66.9.
      On 30 missions of [0.8, 1.25] x [80, 125] km (seeds 3000..) these gains succeed on 0.97 at a success-weighted 47.6 min,
      against 1.00 at 63.3 for the law that flies them only inside the box; the stage-1 gains there: 0.93 at 117.7 against
      66.2. One failure in 30 is why the box stays narrow.'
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
