# The paper's PPO recipe over 5 seeds (params.yaml + params-paper-recipe.yaml: no conjunction
# gate, full throttle authority, the last curriculum stage at 100 m): the ablation of the
# defaults (paper-seeds.yaml). reports/sweeps/paper-recipe-seeds/ was produced by this study
# when it was the default (commit 2177bca, then named paper-seeds; re-running this file
# trains the same recipe under new trial ids). ~10 min per trial, two at a time:
#   satavoid sweep sweeps/paper-recipe-seeds.yaml --num-cpus 2
name: paper-recipe-seeds
description: PPO (the paper's recipe), 5 seeds, paper profile; the rule-based controller as the reference
base_params: ../params.yaml
profile: ../params-paper-recipe.yaml
algorithms: [ppo]
seeds: [7, 1, 2, 3, 4]  # 7: the params.yaml seed
controllers: [ppo, rule_based]  # the other controllers do not depend on the seed: dvc repro
eval_split: eval
telemetry: false
reference: rule_based
resources: {num_cpus: 1}
max_retries: 2
bootstrap_reps: 5000
