# Overlay: DQN with the last chance, a training cost of 1 on the burn it forces, and 1.6M
# steps (docs/operational.md "The same probe at 1.6M steps": 5 of 5 pinned seeds pass issue
# 18's check, reports/operational-seeds-dqn-late-cost-1.6M, trained by the probe this knob
# replaces, bit for bit: tests/test_last_chance_cost.py). exploration_fraction 0.0375: the
# epsilon decay over the first 60k steps, as at 600k. The 5-seed study:
#   satavoid apply-profile params-operational-dqn-late-cost.yaml --params tmp/dlc/params.yaml
#   satavoid operational-seeds --params tmp/dlc/params.yaml --algos dqn --jobs 2 \
#       --work tmp/dlc/work --out reports/operational-seeds-dqn-late-cost-knob
operational:
  learned:
    dqn:
      last_chance_log10: -4.3
      last_chance_cost: 1.0
      total_timesteps: 1600000
      exploration_fraction: 0.0375
