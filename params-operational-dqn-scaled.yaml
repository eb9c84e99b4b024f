# A DQN probe that did not work (docs/operational.md "DQN's value of waiting"): the
# operational reward scaled by 0.1 (every operational.env weight x 0.1), an overlay on
# params.yaml for a DQN-only seed study:
#   cp params.yaml tmp/params-operational-dqn-scaled.full.yaml
#   .venv/bin/satavoid apply-profile params-operational-dqn-scaled.yaml --params tmp/params-operational-dqn-scaled.full.yaml
#   .venv/bin/satavoid operational-seeds --params tmp/params-operational-dqn-scaled.full.yaml \
#       --algos dqn --seeds 3,5 --jobs 2 --work .cache/operational-seeds-dqn-scaled --out tmp/os
# Why it was tried: SB3's DQN fits Q with the Huber loss (smooth L1, beta 1), so a TD error
# beyond 1 pulls no harder than an error of 1, and the missed-event penalty (-50) is learned
# towards a median: params.yaml's seed-1 DQN values waiting at the final CDM at -1.3 where
# its exact value is -51.8. Scaled by 0.1 an error of 50 pulls 5x as hard.
# What it did (validation stream, 10,000 events; seeds 3 and 5): a policy that manoeuvres
# far too often, unnecessary manoeuvres 45 % / 49 % at 100k steps and 36 % / 39 % at 200k
# (delta-v 17.7x / 19.5x, then 13.5x / 14.3x the rule's), against 1.8 % and 2.2 % for the
# unscaled seed 1; stopped at 200k. x0.02 (every penalty inside the quadratic zone) was
# worse: 61 % at 100k, as was the squared loss unscaled (docs/probes/dqn_mse_loss.py). Only
# training sees these weights; validation and evaluation do not.
operational:
  env:
    w_risk: 0.1
    w_missed: 5.0
    w_dv_per_cmps: 3.0
    w_manoeuvre: 0.01
    w_box: 1.0
    w_unnecessary: 0.1
