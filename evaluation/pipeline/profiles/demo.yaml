# A smoke run of every stage in minutes on a laptop CPU: `make demo`, `python -m evaluation.pipeline --profile demo`.
# Fields and their meaning: evaluation/pipeline/profiles.py (Profile); what is not set here is the field's default.
name: demo
description: A smoke run of every stage in minutes; its numbers mean nothing.
frames: 3000
vae_profile: cpu
vae_max_steps: 300
table_methods: [ours]
scenarios: [intersection5]
seeds: [0]
rl_steps: 2000
curriculum:
- {vehicles: 0, steps: 500}
- {vehicles: 10, steps: 500}
- {vehicles: 50, steps: 500}
- {vehicles: 100, steps: 0}
eval_vehicles: [10, 100]
eval_runs: 1
eval_episodes: 5
generalise: false
record: 1
references: [rule]
latent_figures: false
