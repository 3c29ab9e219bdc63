# The paper's scale, for a GPU machine: `make reproduce PROFILE=paper`, `python -m evaluation.pipeline --profile paper`.
# Fields and their meaning: evaluation/pipeline/profiles.py (Profile); what is not set here is the field's default.
name: paper
description: The paper's scale, for a GPU machine.
frames: 200000
vae_profile: paper
vae_max_steps: 0
table_methods: [dqn_cnn_e2e, sac_ae, curl, dqn_rec, ours]
ablation_methods: [dqn_rec, dqn_rec_plan, dqn_rec_pred, dqn_rec_plan_pred, ours]
fractions: {half: 0.5, quarter: 0.25}
fraction_method: ours
fraction_baselines: [dqn_rec]
scenarios: [roundabout, intersection5]
seeds: [0, 1, 2, 3, 4]
rl_steps: 500000
curriculum:
- {vehicles: 0, steps: 50000}
- {vehicles: 10, steps: 100000}
- {vehicles: 50, steps: 150000}
- {vehicles: 100, steps: 0}
curve_control: full
num_envs: 4
jobs: 2
workers: 4
