# The budget study (issue: what a bigger budget buys the paper's agent): `python -m evaluation.pipeline --profile budget`.
# The `cpu` profile's protocol on intersection5 for ours, dqn_rec and ours_aff, run once per budget in `budgets`
# (each its own pipeline root <root>/b<k>k: rl_steps = the budget, the curriculum's stage lengths scaled with it);
# snapshot selection on validation seeds; tables of 3 runs x 100 episodes. Fields: evaluation/pipeline/profiles.py.
name: budget
description: >-
  What a bigger budget buys: ours, dqn_rec and ours_aff on intersection5 with the cpu profile's recipe
  (training/configs/cpu_drive.yaml: speed control, headway term, one env, 0.5 s decisions) at 45 k, 90 k and
  180 k decisions, 3 training seeds each; the curriculum keeps its shape (0 / 10 / 50 vehicles for 4.4 / 15.6 /
  31.1 % of the budget, then 100); epsilon decays over the same 30 % of the budget; every other setting is
  the same at every budget. Each run keeps its last 5 snapshots and one is chosen on validation seeds (the same
  rule for every method); tables of 3 runs x 100 episodes on the evaluation seeds, run i = the agent of
  training seed i.
frames: 20000
vae_profile: cpu
vae_max_steps: 0
table_methods: [dqn_rec, ours, ours_aff]
scenarios: [intersection5]
seeds: [0, 1, 2]
rl_steps: 45000
budgets: [45000, 90000, 180000]
curriculum:
- {vehicles: 0, steps: 2000}
- {vehicles: 10, steps: 7000}
- {vehicles: 50, steps: 14000}
- {vehicles: 100, steps: 0}
num_envs: 1
jobs: 2
workers: 2
snapshots: 5
select_episodes: 20
eval_runs: 3
eval_episodes: 100
generalise: false
record: 0
latent_figures: false
# the shipped paper-loss CPU VAEs (20 epochs each, the same settings for rec and rec_plan_pred): no dataset to build
vae_from: models/vae
rl_config: training/configs/cpu_drive.yaml
