# The study as a DAG: fetch_tle -> build_blueprints -> train_ppo, train_dqn -> evaluate -> report.
# fetch_tle has no time dependence: once run, DVC keeps its snapshot until its code or params
# change. Fetch fresh CelesTrak data on purpose with `dvc repro -f fetch_tle`.
stages:
  fetch_tle:
    meta: {minutes: 1}  # satavoid repro's scheduling estimate: minutes of this stage two
    # at a time on the 2-core machine (the 2026-12-24 make repro; only the ratios matter)
    cmd: python pipeline/fetch_tle.py
    deps:
      - pipeline/fetch_tle.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/astro/__init__.py
      - src/satavoid/config.py
      - src/satavoid/fileio.py
      - src/satavoid/astro/tle.py
      - src/satavoid/astro/celestrak.py
    params:
      - tle
    outs:
      - data/raw/tle:
          persist: true  # keeps the 2-hour CelesTrak no-refetch rule working under dvc repro

  build_blueprints:
    meta: {minutes: 1}  # satavoid repro's scheduling estimate
    cmd: python pipeline/build_blueprints.py
    deps:
      - pipeline/build_blueprints.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/fileio.py
      - src/satavoid/config.py  # the manifest's params hash covers the code's defaults
      - src/satavoid/scenario
      - src/satavoid/astro
      - src/satavoid/env/core.py
      - data/raw/tle
    params:
      - seed
      - physics
      - scenario
      - env.max_steps
      - env.obs_debris
    outs:
      - data/blueprints

  train_ppo:
    meta: {minutes: 43}  # satavoid repro's scheduling estimate
    cmd: python pipeline/train_ppo.py
    deps:
      - pipeline/train_ppo.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/controllers/__init__.py
      - src/satavoid/controllers/base.py
      - src/satavoid/controllers/impulsive.py
      - src/satavoid/controllers/rule_based.py
      - src/satavoid/config.py
      - src/satavoid/risk
      - src/satavoid/fileio.py
      - src/satavoid/tracking.py
      - src/satavoid/mlflow_models.py
      - src/satavoid/determinism.py
      - src/satavoid/controllers/model_spec.py
      - src/satavoid/training
      - src/satavoid/env
      - src/satavoid/astro
      - src/satavoid/scenario
      - src/satavoid/controllers/learned.py
      - src/satavoid/controllers/policies.py
      - data/blueprints
    params:
      - physics
      - scenario
      - env
      - reward
      - training.curriculum
      - training.eval_every_steps
      - training.validation_episodes
      - training.torch_threads
      - training.use_checkpoint
      - training.tensorboard
      - training.reward_scale
      - training.env_seed
      - training.ppo
      - risk
    outs:
      - models/ppo

  train_dqn:
    meta: {minutes: 13}  # satavoid repro's scheduling estimate
    cmd: python pipeline/train_dqn.py
    deps:
      - pipeline/train_dqn.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/controllers/__init__.py
      - src/satavoid/controllers/base.py
      - src/satavoid/controllers/impulsive.py
      - src/satavoid/controllers/rule_based.py
      - src/satavoid/config.py
      - src/satavoid/risk
      - src/satavoid/fileio.py
      - src/satavoid/tracking.py
      - src/satavoid/mlflow_models.py
      - src/satavoid/determinism.py
      - src/satavoid/controllers/model_spec.py
      - src/satavoid/training
      - src/satavoid/env
      - src/satavoid/astro
      - src/satavoid/scenario
      - src/satavoid/controllers/learned.py
      - data/blueprints
    params:
      - physics
      - scenario
      - env
      - reward
      - training.curriculum
      - training.eval_every_steps
      - training.validation_episodes
      - training.torch_threads
      - training.use_checkpoint
      - training.tensorboard
      - training.reward_scale
      - training.env_seed
      - training.dqn
      - risk
    outs:
      - models/dqn

  evaluate:
    meta: {minutes: 15}  # satavoid repro's scheduling estimate
    cmd: python pipeline/evaluate.py
    deps:
      - pipeline/evaluate.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/config.py
      - src/satavoid/risk
      - src/satavoid/fileio.py
      - src/satavoid/tracking.py
      - src/satavoid/mlflow_models.py
      - src/satavoid/determinism.py
      - src/satavoid/evaluation
      - src/satavoid/controllers
      - src/satavoid/env
      - src/satavoid/astro
      - src/satavoid/scenario
      - data/blueprints
      - models/ppo
      - models/dqn
    params:
      - physics
      - env
      - reward
      - controllers
      - evaluation
      - training.dqn.a0
      - training.ppo.action_deadband
      - risk
      - scenario
    outs:
      - data/eval
      - data/telemetry
      - data/cdm
      - reports/metrics.json:  # every metric per controller (docs/contracts.md)
          cache: false
    metrics:
      - reports/headline.json:  # the compact headline set (dvc metrics / exp show)
          cache: false

  report:
    meta: {minutes: 1}  # satavoid repro's scheduling estimate
    cmd: python pipeline/report.py
    deps:
      - pipeline/report.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/astro/__init__.py
      - src/satavoid/astro/constants.py
      - src/satavoid/astro/dynamics.py
      - src/satavoid/env/__init__.py
      - src/satavoid/env/reward.py
      - src/satavoid/evaluation/__init__.py
      - src/satavoid/evaluation/metrics.py
      - src/satavoid/config.py
      - src/satavoid/fileio.py
      - src/satavoid/tracking.py
      - src/satavoid/reporting
      - reports/metrics.json
      - data/eval
      - data/telemetry
      - models/ppo
      - models/dqn
    params:
      - report
      - training.curriculum
      - scenario.sat_radius_m
      - scenario.debris_radius_m
      - scenario.margin_m
      - reward.safety_buffer_m
      - physics.control_interval_s
      - physics.thrust_frame
      - evaluation.controllers
    outs:
      - reports/tables:
          cache: false
      - reports/figures:
          cache: false
      - reports/plots:
          cache: false
      - reports/README.md:
          cache: false

  # the operational GEO profile (docs/operational.md): independent of the paper branch;
  # PPO and DQN learn when to manoeuvre and how hard (the decision head), the rule's
  # solver computes the burn
  train_operational_ppo:
    meta: {minutes: 33}  # satavoid repro's scheduling estimate
    cmd: python pipeline/train_operational.py ppo
    # every satavoid module a training loads (tests/test_stage_deps.py checks it), file by
    # file in operational/ so that report.py and cdm_out.py edits do not retrain
    deps: &operational_train_deps
      - pipeline/train_operational.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/cli.py
      - src/satavoid/config.py
      - src/satavoid/fileio.py
      - src/satavoid/tracking.py
      - src/satavoid/determinism.py
      - src/satavoid/controllers/__init__.py
      - src/satavoid/controllers/base.py
      - src/satavoid/controllers/impulsive.py
      - src/satavoid/controllers/learned.py
      - src/satavoid/controllers/model_spec.py
      - src/satavoid/controllers/rule_based.py
      - src/satavoid/env
      - src/satavoid/scenario
      - src/satavoid/operational/__init__.py
      - src/satavoid/operational/burns.py
      - src/satavoid/operational/controllers.py
      - src/satavoid/operational/decision.py
      - src/satavoid/operational/env.py
      - src/satavoid/operational/evaluate.py
      - src/satavoid/operational/scenario.py
      - src/satavoid/operational/criteria.py
      - src/satavoid/operational/selection.py
      - src/satavoid/operational/train.py
      - src/satavoid/astro
      - src/satavoid/risk
    params: &operational_train_params
      - operational
      - training.torch_threads
    outs:
      - models/operational/ppo

  train_operational_dqn:
    meta: {minutes: 42}  # satavoid repro's scheduling estimate
    cmd: python pipeline/train_operational.py dqn
    deps: *operational_train_deps
    params: *operational_train_params
    outs:
      - models/operational/dqn

  evaluate_operational:
    meta: {minutes: 7}  # satavoid repro's scheduling estimate
    cmd: python pipeline/evaluate_operational.py
    deps:  # every satavoid module it loads (tests/test_stage_deps.py checks it)
      - pipeline/evaluate_operational.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/cli.py
      - src/satavoid/config.py
      - src/satavoid/fileio.py
      - src/satavoid/controllers/__init__.py
      - src/satavoid/controllers/base.py
      - src/satavoid/controllers/impulsive.py
      - src/satavoid/controllers/learned.py
      - src/satavoid/controllers/model_spec.py
      - src/satavoid/controllers/rule_based.py
      - src/satavoid/env
      - src/satavoid/scenario
      - src/satavoid/evaluation/__init__.py
      - src/satavoid/evaluation/metrics.py
      - src/satavoid/operational
      - src/satavoid/astro
      - src/satavoid/risk
      - src/satavoid/reporting
      - models/operational/ppo
      - models/operational/dqn
    params:
      - operational
      - report.dpi
      - report.sample_episodes
      - risk.cdm.originator
    outs:
      - reports/operational/metrics.json:
          cache: false
      - reports/operational/table.md:
          cache: false
      - reports/operational/table.csv:
          cache: false
      - reports/operational/table.tex:
          cache: false
      - reports/operational/figures:
          cache: false
      - reports/operational/cdm:
          cache: false
    metrics:
      - reports/operational/headline.json:
          cache: false

  # robustness suite (docs/robustness.md): every controller on scenario variants the agents
  # were not trained on (seeded blueprints generated on the fly, not stored)
  evaluate_robustness:
    meta: {minutes: 21}  # satavoid repro's scheduling estimate
    cmd: python pipeline/evaluate_robustness.py
    deps:
      - pipeline/evaluate_robustness.py
      - src/satavoid/cli.py
      - src/satavoid/__init__.py
      - src/satavoid/simd.py
      - src/satavoid/tracking.py
      - src/satavoid/config.py
      - src/satavoid/fileio.py
      - src/satavoid/determinism.py
      - src/satavoid/evaluation
      - src/satavoid/controllers
      - src/satavoid/env
      - src/satavoid/astro
      - src/satavoid/scenario
      - src/satavoid/risk
      - src/satavoid/reporting
      - data/raw/tle
      - models/ppo
      - models/dqn
    params:
      - profile
      - robustness
      - physics
      - scenario
      - env
      - reward
      - controllers
      - evaluation
      - training.dqn.a0
      - training.ppo.action_deadband
      - training.torch_threads
      - risk
      - report.dpi
    outs:
      - reports/robustness/metrics.json:
          cache: false
      - reports/robustness/table.md:
          cache: false
      - reports/robustness/table.csv:
          cache: false
      - reports/robustness/table.tex:
          cache: false
      - reports/robustness/figures:
          cache: false

plots:
  - success_rate:
      template: bar_horizontal
      x: success_rate
      y:
        reports/plots/success.csv: name
  - cumulative_dv:
      template: linear
      x: t_s
      y_label: mean cumulative delta-v (m/s)
      y:
        reports/plots/cumulative_dv/ppo.csv: dv_mean_mps
        reports/plots/cumulative_dv/dqn.csv: dv_mean_mps
        reports/plots/cumulative_dv/rule_based.csv: dv_mean_mps
        reports/plots/cumulative_dv/impulsive.csv: dv_mean_mps
        reports/plots/cumulative_dv/no_action.csv: dv_mean_mps
        reports/plots/cumulative_dv/optimal.csv: dv_mean_mps
  - min_distance:
      template: linear
      x: t_s
      y_label: running min distance (m)
      y:
        reports/plots/min_distance/ppo.csv: d_min_mean_m
        reports/plots/min_distance/dqn.csv: d_min_mean_m
        reports/plots/min_distance/rule_based.csv: d_min_mean_m
        reports/plots/min_distance/impulsive.csv: d_min_mean_m
        reports/plots/min_distance/no_action.csv: d_min_mean_m
        reports/plots/min_distance/optimal.csv: d_min_mean_m
  # copies of models/<algo>/*.csv made by the report stage: `dvc plots diff` cannot read
  # files inside the models/ output folders (DataIndexDirError)
  - training_reward:
      x: timesteps
      y:
        reports/plots/training/ppo_progress.csv: ep_rew_mean
        reports/plots/training/dqn_progress.csv: ep_rew_mean
  - validation_success:
      x: timesteps
      y:
        reports/plots/training/ppo_validation.csv: success_rate
        reports/plots/training/dqn_validation.csv: success_rate
  - reports/figures
  - reports/operational/figures
  - reports/robustness/figures
