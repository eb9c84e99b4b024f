# The paper's learner recipe (the ablation of issue 18's defaults): PPO's action head without
# the conjunction gate, at full constant throttle authority, in any direction, and the
# paper's curriculum (the last stage at a 100 m debris radius). Apply onto a copy of
# params.yaml with
#   satavoid apply-profile params-paper-recipe.yaml --params P
# (README "Results": the 5-seed study of this recipe is reports/sweeps/paper-recipe-seeds/).
profile: paper
training:
  curriculum:
    - {name: basic, steps: 250000, collision_probability: 0.4, debris_radius_m: 25.0}
    - {name: intermediate, steps: 350000, collision_probability: 0.6, debris_radius_m: 50.0}
    - {name: advanced, steps: 400000, collision_probability: 1.0, debris_radius_m: 100.0}
  ppo:
    threat_gate: null
    action_scale: 1.0
    urgency_tca_s: null
    encounter_plane: false
