# Small profile: the whole DAG in a few minutes (CI, first-time users).
# Apply onto params.yaml with `python pipeline/apply_profile.py params-smoke.yaml`
# (deep merge, validated), or pass single keys with `dvc exp run -S key=value`.
profile: smoke
tle:
  offline: true
scenario:
  n_debris: [5, 15]
  train: {seed: 1001, episodes: 16}
  validation: {seed: 2002, episodes: 8}
  eval: {seed: 3003, episodes: 24}
env:
  max_steps: 60
training:
  eval_every_steps: 1024
  validation_episodes: 4
  curriculum:
    - {name: basic, steps: 1024, collision_probability: 0.4, debris_radius_m: 25.0, ttc_steps: [4, 22]}
    - {name: intermediate, steps: 1024, collision_probability: 0.6, debris_radius_m: 50.0, ttc_steps: [4, 22]}
    - {name: advanced, steps: 1024, collision_probability: 1.0, debris_radius_m: 50.0, ttc_steps: [4, 22]}
  ppo:
    total_timesteps: 3072
    n_envs: 4
    n_steps: 128
    batch_size: 64
    n_epochs: 2
  dqn:
    total_timesteps: 3072
    n_envs: 4
    learning_starts: 256
    buffer_size: 5000
    batch_size: 64
    target_update_interval: 500
evaluation:
  batch_size: 24
  row_group_rows: 5000
operational:
  events: 60
  chunk_events: 60
  learned:  # a few hundred episodes: the smoke checks the plumbing, not the policy
    ppo: {total_timesteps: 5376, n_envs: 8, rollout_episodes: 4, batch_size: 168, n_epochs: 2}
    dqn: {total_timesteps: 5000, n_envs: 8, learning_starts: 1000, buffer_size: 5000,
          select_every_steps: 2500}
    validation_events: 60
robustness:  # a few episodes per variant; the smoke episodes end at step 60
  episodes: 6
  variants:
    long_warning:
      overrides:
        scenario.collision.ttc_steps: [40, 55]
