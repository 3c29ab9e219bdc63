# The paper's two state-of-the-art pixel baselines as their authors run them (continuous actions), on the cpu
# profile's protocol: `python -m evaluation.pipeline --profile baselines` (the run: docs/results/reproduce/baselines).
# Their rows sit beside the cpu profile's published rows: the same recipe, budget, pixel schedule, evaluation seeds
# and references (the reference rows come out equal to the cpu run's). Fields: evaluation/pipeline/profiles.py.
name: baselines
description: >-
  SAC-AE and CURL with continuous acceleration (control 'accel': one command in [-1, 1], the route tracker steers),
  trained and evaluated as the cpu profile's agents: the CPU driving recipe (training/configs/cpu_drive.yaml), 45 k
  decisions, the cpu profile's curriculum, 3 seeds, one gradient step on 32 transitions per 4 decisions (the cpu
  profile's pixel schedule), tables of 3 runs x 30 episodes on the same evaluation seeds; unlike the cpu profile's
  published run, each agent keeps its last 5 snapshots and the tables evaluate the one chosen on validation seeds.
  No VAE, dataset or ablation.
frames: 0
vae_profile: cpu
vae_max_steps: 0
table_methods: [sac_ae_continuous, curl_continuous]
scenarios: [roundabout, intersection5]
seeds: [0, 1, 2]
rl_steps: 45000
curriculum:
- {vehicles: 0, steps: 2000}
- {vehicles: 10, steps: 7000}
- {vehicles: 50, steps: 14000}
- {vehicles: 100, steps: 0}
num_envs: 1
jobs: 2
snapshots: 5
eval_runs: 3
eval_episodes: 30
latent_figures: false
record: 1
rl_config: training/configs/cpu_drive.yaml
method_overrides:
  # the auto-encoder's encoder learning rate 1e-4 (SAC-AE: 1e-3), chosen on training seed 0 and validation seeds
  # (docs/results/sac-collapse): with 1e-3 the agent stood on every seed
  sac_ae_continuous: {train_every: 4, batch_size: 32, agent: {ae: {encoder_lr: 0.0001}}}
  curl_continuous: {train_every: 4, batch_size: 32}
