# The default PPO's seed variability: PPO trained with 5 seeds on the paper profile
# (params.yaml: the conjunction gate, throttle authority 0.2 with urgency, the encounter
# plane; 1,015,808 steps each), PPO and the rule-based controller evaluated on the 1,000
# fixed eval blueprints (the paper's recipe: paper-recipe-seeds.yaml). ~13 min per trial on
# one core of the 2-core machine (two at a time; 65 min for the five beside make repro):
#   satavoid sweep sweeps/paper-seeds.yaml --num-cpus 2
# or on a cluster (docs/sweeps.md):
#   satavoid sweep sweeps/paper-seeds.yaml --address HEAD:6379 --tracking-uri http://HOST:5000
name: paper-seeds
description: PPO (default recipe), 5 seeds, paper profile; the rule-based controller as the reference
base_params: ../params.yaml
algorithms: [ppo]
seeds: [7, 1, 2, 3, 4]  # 7: the params.yaml seed
controllers: [ppo, rule_based]  # the other controllers do not depend on the seed: dvc repro
eval_split: eval
telemetry: false
reference: rule_based
resources: {num_cpus: 1}
max_retries: 2
bootstrap_reps: 5000
