algo: ppo
env_id: TetherRetrieve-v0
seed: 2
n_timesteps: 800000
n_envs: 16
policy: MlpPolicy
normalize: true
env_kwargs:
  l0_range_km:
  - 20.0
  - 150.0
  lm_range_km:
  - 0.5
  - 5.0
  randomize:
    l_km: 2.0
    ldot_km_per_min: 0.05
    theta_deg: 5
    thetadot_deg_per_min: 0.5
    phi_deg: 5
    phidot_deg_per_min: 0.5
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
  n_epochs: 5
  learning_rate: 0.0001
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -2.0
residual_scale: 0.3
residual_base: rate_tracking
residual_base_gains:
  gains:
    c: 0.30850512961391563
    taper: 3.259059901895579
    k_theta: 0.0
    k_dtheta: 0.774844005271516
    g_phi: 0.9974880569097782
    eps: 0.0004865803494077166
    u_max: 0.8465483521135718
    k_d: 5.618452856312336
    phi_fade: 0.0
    brake_frac: 0.0
    kp: 0.0
    gate_s0: -2.0
    gate_w: 1.0
    gate_dth: 0.0
    phi_a0: 0.0
    hold_frac: 0.0
    a_hold: 0.5
    phi_off: 0.05
  score_min: 182.09655172413792
  training_success_rate: 1.0
  trials: 200
  missions: 12
  starts: 2
  seed: 1000
  paper_starts: 4
  exact: 1
  objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
  note: CMA-ES (200 trials, none better than its start) from the previous gains (k_theta
    = 0, 150 trials in their own study, none better than the gains before them with
    k_theta = 0) plus phi_off = 0.05 rad, picked by hand from 0.05 and 0.1 on this
    objective (186.2 -> 182.1 min; 0.1 gave 223.5)
  regions:
  - l0_km:
    - 90.0
    - 110.0
    lm_km:
    - 0.9
    - 1.1
    gains:
      c: 0.5557448013000778
      taper: 2.2061425649437325
      k_theta: 0.4332099098152963
      k_dtheta: 0.6307435369431147
      g_phi: 1.0307018024368626
      eps: 6.653732298946565e-05
      u_max: 2.6043282391924123
      k_d: 11.281576147449101
      phi_fade: 0.34046050630281754
      brake_frac: 0.0
      kp: 0.0
      gate_s0: -2.0
      gate_w: 1.0
      gate_dth: 0.0
      phi_a0: 0.06519552283777763
      hold_frac: 0.0
      a_hold: 0.5
      phi_off: 0.046954412914817105
    score_min: 172.35714285714286
    training_success_rate: 1.0
    trials: 250
    missions: 8
    starts: 1
    seed: 1000
    paper_starts: 40
    exact: 1
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'The paper''s own retrieval mission, +-10 % (l0 in [90, 110] km, lm in [0.9,
      1.1] km), tuned in two stages from the [70, 150] km region''s gains. Stage 1,
      the exact start and 8 randomized paper starts with every episode cut at 200
      min: python -m agents.tune_classical --scenario retrieve --missions 0 --paper-starts
      8 --exact 1 --deadline-min 200 --trials 1000 --sigma0 0.08 --popsize 16 --ipop
      --x0 ''<the [70, 150] km region gains>'' --storage sqlite:///runs/retrieve_deadline200.db,
      stopped after 199 trials (about 320 s): 9/9 by 200 min, score 177.1. (Two earlier
      stage-1 tries found nothing better than their start: --deadline-min 190 --sigma0
      0.25 (220 trials) and --deadline-min 195 --sigma0 0.25 (260 trials).) This study
      (full-length episodes): --region 90:110,0.9:1.1 --missions 8 --starts 1 --paper-starts
      40 --exact 1 --trials 250 --sigma0 0.05 --popsize 16 --x0 ''<the stage-1 best>''
      (about 1090 s): 186.1 (0.96 success) -> 172.4 (1.00); the [70, 150] km region''s
      gains score 199.35 on this set. Held out: 40 randomized paper starts (seeds
      8700..) 1.00 success at 170.3 min against 0.975 at a success-weighted 203.3
      for the law without this region; 39 missions of the box (seeds 8800..) 1.00
      at 167.9 against 197.3. On 39 missions of the wider [70, 150] x [0.5, 5] km
      box (seeds 8800..) these gains gave 1.00 at 156.6 against 181.8 for that region''s
      own gains; the box was fixed before that check and is left as it is.'
  - l0_km:
    - 70.0
    - 150.0
    lm_km:
    - 0.5
    - 5.0
    gains:
      c: 0.5557448013000778
      taper: 2.2061425649437325
      k_theta: 0.4332099098152963
      k_dtheta: 0.6307435369431147
      g_phi: 1.0307018024368626
      eps: 6.653732298946565e-05
      u_max: 2.6043282391924123
      k_d: 11.281576147449101
      phi_fade: 0.34046050630281754
      brake_frac: 0.0
      kp: 0.0
      gate_s0: -2.0
      gate_w: 1.0
      gate_dth: 0.0
      phi_a0: 0.06519552283777763
      hold_frac: 0.0
      a_hold: 0.5
      phi_off: 0.046954412914817105
    score_min: 158.71034482758623
    training_success_rate: 1.0
    trials: 1
    missions: 24
    starts: 1
    seed: 1000
    paper_starts: 4
    exact: 1
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'The gains of the paper-mission region (l0 in [90, 110] km, lm in [0.9,
      1.1] km; see its note), scored here on this region''s own training set with
      one trial: python -m agents.tune_classical --scenario retrieve --region 70:150,0.5:5
      --missions 24 --starts 1 --paper-starts 4 --exact 1 --trials 1 --x0 ''<the paper-mission
      region gains>'' --write: 158.7 min (success 1.00), against 183.7 for the gains
      this region had (225 CMA-ES trials of --region 70:150,0.5:5 --missions 24 --starts
      1 --paper-starts 4 --exact 1 --sigma0 0.1, from the base retrieve gains). Held
      out: 39 missions of the box (seeds 8800..) 1.00 success at 156.6 min against
      181.8 for the previous gains; then, to confirm on fresh seeds, 40 missions x
      2 starts (seeds 9000..) 1.00 at 155.3 against 1.00 at 181.8.'
  - l0_km:
    - 20.0
    - 70.0
    lm_km:
    - 0.5
    - 5.0
    gains:
      c: 0.5557448013000778
      taper: 2.2061425649437325
      k_theta: 0.4332099098152963
      k_dtheta: 0.6307435369431147
      g_phi: 1.0307018024368626
      eps: 6.653732298946565e-05
      u_max: 2.6043282391924123
      k_d: 11.281576147449101
      phi_fade: 0.34046050630281754
      brake_frac: 0.0
      kp: 0.0
      gate_s0: -2.0
      gate_w: 1.0
      gate_dth: 0.0
      phi_a0: 0.06519552283777763
      hold_frac: 0.0
      a_hold: 0.5
      phi_off: 0.046954412914817105
    score_min: 121.3916666666667
    training_success_rate: 1.0
    trials: 1
    missions: 24
    starts: 1
    seed: 1000
    paper_starts: 0
    exact: 0
    objective: success-weighted mission time (min) + shaping, agents.tune_classical.score
    note: 'The gains of the paper-mission region (l0 in [90, 110] km, lm in [0.9,
      1.1] km; see its note), scored here on this region''s own training set with
      one trial: python -m agents.tune_classical --scenario retrieve --region 20:70,0.5:5
      --missions 24 --starts 1 --paper-starts 0 --exact 0 --trials 1 --x0 ''<the paper-mission
      region gains>'' --write: 121.4 min (success 1.00), against 139.8 and 159.1 min
      for the base gains on held-out sets. Why: the learned gain selector (agents.harness.selector,
      seed 0) chose these gains for every one of its 6600 training missions; on its
      3729 missions with l0 < 70 km they succeed on 0.9989 at a success-weighted 123.2
      min against 1.0000 at 151.1 for the base gains, so a classical law flies them
      here too. Held out, 40 missions x 2 starts of this box: seeds 9100.. 0.988 success
      at 116.5 min against 1.000 at 139.8 for the base gains; seeds 9300.. 0.988 at
      130.6 against 1.000 at 159.1 (the two failures collapse, at lm = 0.74 and 0.62
      km). A CMA-ES study from these gains on this box (200 trials, --sigma0 0.05
      --popsize 16: 121.39 -> 117.40) held out worse (0.925 and 0.912 success), so
      it is not used.'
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
  from: DIR/es1
  seed: 5
  generations: 16
  popsize: 10
  sigma0: 0.01
  n_missions: 340
  n_paper_starts: 40
  train_seed: 504000
  best_generation: 2
  validation_score: 127.74425427872863
  validation_success: 1.0
  validation_missions: 400
  parameters: 65
  residual_finish: null
  engine: optuna CmaEsSampler
  study: es_seed5
  previous:
    from: DIR/ppo
    seed: 2
    generations: 48
    popsize: 10
    sigma0: 0.02
    n_missions: 360
    n_paper_starts: 8
    train_seed: 204000
    best_generation: 47
    validation_score: 127.76552567237164
    validation_success: 1.0
    validation_missions: 400
    parameters: 65
    residual_finish: null
    engine: optuna CmaEsSampler
    study: es_seed2
