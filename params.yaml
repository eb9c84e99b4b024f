# satavoid parameters. Validated on load by src/satavoid/config.py: unknown keys,
# wrong types and out-of-range values are errors naming the key.
profile: paper  # paper | smoke: the key of reports/headline.json
seed: 20260101
physics:
  integrator: rk4
  integration_step_s: 10.0
  control_interval_s: 10.0
  j2: true
  sun: true
  moon: true
  ephemeris: builtin
  ephemeris_grid_s: 1800.0
  thrust_frame: rtn
  max_thrust_mps2: 0.15
  isp_s: 300.0
tle:
  base_url: https://celestrak.org/NORAD/elements/gp.php
  groups:
  - geo
  - cosmos-2251-debris
  - fengyun-1c-debris
  - iridium-33-debris
  - cosmos-1408-debris
  timeout_s: 20.0
  retries: 3
  backoff_s: 2.0
  min_refetch_interval_s: 7200.0
  user_agent: satavoid/0.1 (research pipeline; collision-avoidance study)
  offline: false
  snapshot_dir: ../shared/data/celestrak-2024-12-03
  snapshot_files:
    geo: active.tle
    cosmos-2251-debris: cosmos-2251-debris.tle
    fengyun-1c-debris: fengyun-1c-debris.tle
    iridium-33-debris: iridium-33-debris.tle
    cosmos-1408-debris: cosmos-1408-debris.tle
  synthetic_seed: 424242
  synthetic_geo_count: 600
  synthetic_debris_count: 200
  synthetic_epoch_utc: '2024-12-03T00:00:00'
  max_epoch_age_days: 60.0
  max_epoch_ahead_days: 30.0
  geo_mean_motion_rev_per_day:
  - 0.9
  - 1.1
  geo_max_eccentricity: 0.1
  geo_max_inclination_deg: 180.0
  out_dir: data/raw/tle
scenario:
  source: synthetic
  epoch_utc: '2024-12-03T00:00:00'
  epoch_spread_days: 365.0
  slot_longitude_deg:
  - -180.0
  - 180.0
  agent_mass_kg: 1000.0
  agent_fuel_kg: 300.0
  sat_radius_m: 5.0
  margin_m: 5.0
  debris_radius_m: 50.0
  max_debris: 100
  n_debris:
  - 10
  - 40
  background_range_m:
  - 5000.0
  - 200000.0
  relative_speed_mps:
  - 10.0
  - 1500.0
  background_clearance_m: 2000.0
  collision:
    probability: 1.0
    guarantee: false
    n_threats:
    - 1
    - 1
    ttc_steps:
    - 18
    - 22
    miss_fraction:
    - 0.0
    - 0.5
    max_redraws: 50
  train:
    seed: 1001
    episodes: 2000
  validation:
    seed: 2002
    episodes: 100
  eval:
    seed: 3003
    episodes: 1000
  out_dir: data/blueprints
env:
  max_steps: 1000
  observation: relative
  obs_debris: 100
  relative_slots: 8
  station_keeping_tolerance_m: 50000.0
  threat_horizon_s: 3600.0
  position_scale_m: 100000.0
  velocity_scale_mps: 1000.0
  knowledge: perfect
reward:
  safety_buffer_m: 1000.0
  soft_dv_budget_mps: 20.0
  coast_threshold_mps: 0.005
  large_burn_threshold_mps: 0.2
  smooth_threshold_mps: 0.25
  proximity_penalty: 0.00015
  distance_cap_m: 8000.0
  projected_cap_m: 15000.0
  closing_weight: 0.5
  projected_miss_of: threat
  near_dv_scale: 0.6
  cumulative_exponent: 1.3
  milestone_every: 100
  train:
    collision_penalty: 1000.0
    survival: 0.02
    distance: 0.0002
    coast_bonus: 0.05
    dv_linear: 8.0
    dv_quadratic: 0.8
    large_burn: 4.0
    smoothness: 0.008
    cumulative: 0.3
    projected_miss: 0.0002
    milestone: 0.4
  eval:
    collision_penalty: 50.0
    survival: 2.0
    distance: 1.0
    coast_bonus: 3.0
    dv_linear: 0.5
    dv_quadratic: 0.05
    large_burn: 0.5
    smoothness: 0.0005
    cumulative: 0.02
    projected_miss: 2.0
    milestone: 10.0
controllers:
  rule_based:
    alpha_d: 3.0
    alpha_tau: 2.5
    tau_crit_s: 240.0
    beta: 0.35
    trigger_distance_factor: 4.0
  impulsive:
    horizon_s: 600.0
    clearance_factor: 2.0
    min_time_s: 10.0
  optimal:
    clearance_factor: 1.0001
    fd_step_mps: 0.001
    max_iterations: 20
    replan: false
    replan_horizon_s: 600.0
    bound_margin: 0.001
training:
  # every stage warns 4-22 steps ahead (40-220 s): from about the shortest warning in which
  # a full-throttle dodge still clears two collision radii to the paper's scenario.collision
  # .ttc_steps (18-22); the evaluation splits keep the paper's (docs/robustness.md)
  curriculum:
  - name: basic
    steps: 250000
    collision_probability: 0.4
    debris_radius_m: 25.0
    ttc_steps: [4, 22]
  - name: intermediate
    steps: 350000
    collision_probability: 0.6
    debris_radius_m: 50.0
    ttc_steps: [4, 22]
  - name: advanced
    steps: 400000
    collision_probability: 1.0
    debris_radius_m: 50.0  # the eval radius (the paper's curriculum: 100; params-paper-recipe.yaml)
    ttc_steps: [4, 22]
  eval_every_steps: 20000
  reward_scale: 0.01
  validation_episodes: 50
  torch_threads: 1
  use_checkpoint: final
  tensorboard: false
  env_seed: null
  checkpoint_every_steps: 100000
  cache_dir: .cache/train
  ppo:
    total_timesteps: 1000000
    n_envs: 8
    net_arch:
    - 256
    - 256
    - 128
    n_steps: 2048
    batch_size: 256
    n_epochs: 10
    learning_rate: 0.0003
    ent_coef: 0.01
    vf_coef: 0.5
    max_grad_norm: 0.5
    gamma: 0.995
    gae_lambda: 0.95
    clip_range: 0.2
    target_kl: 0.01
    log_std_init: -0.5
    action_deadband: 0.05
    threat_gate: 2.0  # conjunction gate: thrust only while the top threat's projected miss < 2 collision radii (null: the paper)
    action_scale: 0.2  # throttle authority: at most 0.2 of max thrust per axis and step (1.0: the paper)
    urgency_tca_s: 45.0  # authority clip(45 s / tca, action_scale, 1): full throttle for a threat <= 45 s away (null: constant)
    encounter_plane: true  # no thrust along the top threat's relative velocity (false: the paper)
    max_episode_steps: 100
    seed: 7
  dqn:
    total_timesteps: 1000000
    n_envs: 8
    net_arch:
    - 64
    - 64
    a0: 1.0
    learning_rate: 0.0003
    buffer_size: 200000
    learning_starts: 10000
    batch_size: 256
    gamma: 0.995
    train_freq: 4
    gradient_steps: 1
    target_update_interval: 10000
    exploration_fraction: 0.1
    exploration_final_eps: 0.05
    max_grad_norm: 0.5
    max_episode_steps: null
    seed: 11
    log_every_steps: 10000
evaluation:
  controllers:
  - ppo
  - dqn
  - rule_based
  - impulsive
  - no_action
  - optimal
  episodes: null
  batch_size: 250
  telemetry: true
  row_group_rows: 200000
  require_models: true
  models_dir: models
tracking:
  tracking_uri: null
  experiment_name: satavoid
  timeout_s: 10.0
report:
  dpi: 150
  sample_episodes: 3
risk:
  hbr_m: null
  agent_class: owner_operator
  debris_class: tle_debris
  classes:
    owner_operator:
      sigma_position_rtn_m: [20.0, 100.0, 20.0]
      sigma_velocity_rtn_mps: [0.002, 0.004, 0.002]
      process_noise_mps2: 1.0e-09
    tle_debris:
      sigma_position_rtn_m: [200.0, 1000.0, 200.0]
      sigma_velocity_rtn_mps: [0.02, 0.04, 0.02]
      process_noise_mps2: 1.0e-08
  stm_step_s: 100.0
  cdm:
    write: true
    formats: [kvn, xml]
    originator: SATAVOID
    out_dir: data/cdm
operational:
  env:  # the env for learned controllers (satavoid.operational.env)
    seed: 4005
    dv_max_mps: 0.002
    deadband: 0.005
    fuel_budget_kg: 0.1
    w_risk: 1.0
    risk_log10_floor: -4.3
    w_missed: 50.0
    w_dv_per_cmps: 30.0
    w_manoeuvre: 0.1
    w_collision: 0.0
    w_box: 10.0
    pool_events: null
    # the v2 training recipe (docs/operational.md); params-operational-v1.yaml turns it off
    history_features: true  # + fused-history features (all CDMs so far, combined)
    w_unnecessary: 1.0  # per manoeuvre on an event whose no-burn final CDM is below threshold
    late_start_fraction: 0.2  # training: replay rounds of late high-Pc states
    late_start_cdms: 3  # ... starting at one of the last this many CDMs
  learned:  # learned controllers (docs/operational.md "Learned controllers")
    # the decision head: wait, or fire with a target Pc; the rule's least-delta-v solver
    # computes the burn that brings the current CDM's Pc to it (satavoid.operational.decision)
    targets_log10: [-4.3, -5.0, -6.0]  # discrete head (DQN, PPO): action i >= 1, this target
    target_log10: [-6.0, -4.2]  # box head (ppo.action box): a[1] in [-1, 1] -> log10 target
    # training events only: first-CDM miss spread (sigmas) instead of nominal_miss_sigma_max,
    # more conjunctions that need a manoeuvre; null: the evaluation's
    train_nominal_miss_sigma_max: 3.0
    controllers: [ppo, dqn]  # flown by evaluate_operational (models/operational/<c>)
    seeds: [1, 2, 3, 4, 5]  # satavoid operational-seeds
    # checkpoint selection (<algo>.select_every_steps): the validation events, a stream of
    # their own (not operational.seed's evaluation events nor the training stream)
    validation_seed: 4006
    validation_events: 10000
    ppo:
      action: discrete  # the decision head: discrete (as DQN's) or box
      total_timesteps: 600000
      n_envs: 32
      rollout_episodes: 8  # n_steps = this x 21 decisions
      batch_size: 336
      n_epochs: 10
      learning_rate: 3.0e-04
      gamma: 0.995
      gae_lambda: 0.95
      clip_range: 0.2
      ent_coef: 0.0
      vf_coef: 0.5
      max_grad_norm: 0.5
      net_arch: [64, 64]
      seed: 1
      log_every_steps: 10000
      select_every_steps: null  # no checkpoint selection: the final model
    dqn:
      total_timesteps: 600000
      n_envs: 32
      learning_rate: 3.0e-04
      buffer_size: 200000
      learning_starts: 10000
      batch_size: 256
      gamma: 0.995
      train_freq: 4
      gradient_steps: 1
      target_update_interval: 5000
      exploration_fraction: 0.1
      exploration_final_eps: 0.01
      max_grad_norm: 10.0
      net_arch: [64, 64]
      seed: 1
      log_every_steps: 10000
      select_every_steps: 100000  # keep the best checkpoint on the validation events
  seed: 4004
  events: 10000
  n_threats: [1, 1]  # threats per event, [min, max] drawn per event (max 3)
  chunk_events: 1000
  epoch_utc: '2025-03-01T00:00:00'
  integration_step_s: 60.0
  mass_kg: 3000.0
  thruster: chemical
  thrusters:
    chemical:
      thrust_n: 10.0
      isp_s: 290.0
    electric:
      thrust_n: 0.165
      isp_s: 3500.0
  box_half_width_deg: 0.05
  warning_h: 168.0
  cdm_interval_h: 8.0
  end_after_tca_h: 6.0
  collision_window_h: 6.0
  hbr_m: 20.0
  v_rel_min_mps: 1.0
  v_rel_max_mps: 1500.0
  pc2d_min_vrel_mps: 1.0
  nominal_miss_sigma_max: 5.5
  agent_sigma_first_rtn_m: [10.0, 60.0, 10.0]
  agent_sigma_floor_rtn_m: [2.0, 5.0, 2.0]
  threat_sigma_first_rtn_m: [40.0, 200.0, 40.0]
  threat_sigma_floor_rtn_m: [5.0, 15.0, 5.0]
  sigma_alpha: 1.5
  pc_threshold: 1.0e-04
  pc_target: 1.0e-05
  plan_margin: 0.9
  rule_cutoff_h: 24.0
  impulsive_miss_m: 1000.0
  solver_directions: 48
  bootstrap_resamples: 1000
robustness:  # satavoid evaluate-robustness (docs/robustness.md)
  seed: 5005  # variant k (its position below) draws its episodes from seed + k
  episodes: 200  # per variant: ~8 min for 7 variants x 6 controllers on 2 shared cores
  acceptance_tolerance_pp: 2.0  # reported: PPO no-collision >= optimal's - this (points)
  variants:  # dotted scenario.* overrides of the trained distribution
    nominal:
      description: the trained distribution (reference)
      overrides: {}
    short_warning:
      description: "a short warning, TCA 6-9 control steps ahead (eval episodes 18-22, training draws 4-22)"
      overrides:
        scenario.collision.ttc_steps: [6, 9]
    long_warning:
      description: "a long warning, TCA 60-90 control steps ahead, beyond the trained 4-22"
      overrides:
        scenario.collision.ttc_steps: [60, 90]
    two_three_threats:
      description: two or three collision-course objects
      overrides:
        scenario.collision.n_threats: [2, 3]
    fast_debris:
      description: relative speeds beyond the trained range
      overrides:
        scenario.relative_speed_mps: [1500.0, 3000.0]
    crowded:
      description: many more background objects
      overrides:
        scenario.n_debris: [80, 100]
    other_epoch_slot:
      description: another epoch and a slot-longitude band
      overrides:
        scenario.epoch_utc: '2027-06-01T00:00:00'
        scenario.epoch_spread_days: 30.0
        scenario.slot_longitude_deg: [60.0, 90.0]
