# The operational learned controllers' v1 training recipe, an ablation of params.yaml's v2
# (README "Learned controllers on the operational profile", docs/operational.md):
#   cp params.yaml tmp/params-operational-v1.full.yaml
#   .venv/bin/satavoid apply-profile params-operational-v1.yaml --params tmp/params-operational-v1.full.yaml
# or `dvc exp run -S operational.env.history_features=false -S operational.env.w_unnecessary=0.0
#   -S operational.env.late_start_fraction=0.0`.
# v1: the latest CDM only in the observation, no unnecessary-manoeuvre cost, no late-start
# replay rounds (every observation, reward and training step as before v2, tested), and
# DQN's final model (no checkpoint selection on validation events, added after v2).
operational:
  env:
    history_features: false
    w_unnecessary: 0.0
    late_start_fraction: 0.0
  learned:
    dqn: {select_every_steps: null}
