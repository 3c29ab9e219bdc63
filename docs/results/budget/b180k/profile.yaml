name: budget-b180k
frames: 20000
vae_profile: cpu
vae_max_steps: 0
table_methods:
- dqn_rec
- ours
- ours_aff
scenarios:
- intersection5
seeds:
- 0
- 1
- 2
rl_steps: 180000
curriculum:
- vehicles: 0
  steps: 8000
- vehicles: 10
  steps: 28000
- vehicles: 50
  steps: 56000
- vehicles: 100
  steps: 0
ablation_methods: []
fractions: {}
fraction_method: ''
fraction_baselines: []
control: speed
curve_control: speed
num_envs: 1
jobs: 2
eval_vehicles:
- 10
- 50
- 100
eval_runs: 3
eval_episodes: 100
aggressive:
  roundabout: 0.2
  intersection5: 0.5
  intersection4: 0.5
generalise: false
record: 0
workers: 2
snapshots: 5
select_episodes: 20
references: []
rl_config: training/configs/cpu_drive.yaml
method_overrides: {}
dataset: {}
vae_overrides: {}
rl_overrides: {}
eval_env: {}
latent_figures: false
budgets: []
vae_from: models/vae
description: 'What a bigger budget buys: ours, dqn_rec and ours_aff on intersection5
  with the cpu profile''s recipe (training/configs/cpu_drive.yaml: speed control,
  headway term, one env, 0.5 s decisions) at 45 k, 90 k and 180 k decisions, 3 training
  seeds each; the curriculum keeps its shape (0 / 10 / 50 vehicles for 4.4 / 15.6
  / 31.1 % of the budget, then 100); epsilon decays over the same 30 % of the budget;
  every other setting is the same at every budget. Each run keeps its last 5 snapshots
  and one is chosen on validation seeds (the same rule for every method); tables of
  3 runs x 100 episodes on the evaluation seeds, run i = the agent of training seed
  i. This run: the 180000-decision budget.'
