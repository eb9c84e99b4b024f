# Overlay: DQN with the last chance (docs/operational.md "DQN's value of waiting"): at the
# final CDM a wait above operational.pc_threshold becomes a burn to 10^-4.3, the cheapest of
# the discrete head's targets, in training and in flight. The 5-seed study:
#   satavoid apply-profile params-operational-dqn-last-chance.yaml --params tmp/lc/params.yaml
#   satavoid operational-seeds --params tmp/lc/params.yaml --algos dqn --jobs 2 \
#       --work tmp/lc/work --out reports/operational-seeds-dqn-last-chance
operational:
  learned:
    dqn:
      last_chance_log10: -4.3
