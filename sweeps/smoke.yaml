# Tiny sweep for CI and first runs: 2 settings x 2 seeds of PPO on the smoke profile
# (3,072 steps each, ~1 min a trial on one core). `satavoid sweep sweeps/smoke.yaml`
# (docs/sweeps.md). Its outputs go to .cache/sweeps/smoke and reports/sweeps/smoke.
name: smoke
description: PPO learning rate, 2 settings x 2 seeds, smoke profile
base_params: ../params.yaml
profile: ../params-smoke.yaml
set:
  training.ppo.net_arch: [64, 64]
  training.checkpoint_every_steps: 1024
algorithms: [ppo]
seeds: [0, 1]
grid:
  training.ppo.learning_rate: [3.0e-4, 1.0e-3]
controllers: [ppo, rule_based, no_action]
eval_split: eval
reference: rule_based
resources: {num_cpus: 1}
max_retries: 2
bootstrap_reps: 2000
