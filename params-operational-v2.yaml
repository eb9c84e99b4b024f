# The operational learned controllers' v2 training recipe (README "Operational profile",
# docs/operational.md "Learned controllers"), applied onto params.yaml for the seed study:
#   cp params.yaml tmp/params-operational-v2.full.yaml
#   .venv/bin/satavoid apply-profile params-operational-v2.yaml --params tmp/params-operational-v2.full.yaml
# Chosen from a diagnosis of the training stream's states, before any evaluation:
# - the v1 policies left high-Pc events unmanoeuvred at the final CDM (pc 0.1-0.7: their
#   critics valued those states at -1 to -5 against a true -53), states seen a few hundred
#   times in a whole training -> late starts replay them (a fifth of the rounds);
# - the observation had the latest CDM only, while every CDM so far is an independent
#   measurement of the same miss -> fused-history features;
# - the reward had no term for the operational metric "unnecessary manoeuvre" -> one, worth
#   about one typical 24 h burn (1 / 30 cm/s).
operational:
  env:
    history_features: true
    w_unnecessary: 1.0
    late_start_fraction: 0.2
    late_start_cdms: 3
