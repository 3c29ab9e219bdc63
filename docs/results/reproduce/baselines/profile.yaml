name: baselines
frames: 0
vae_profile: cpu
vae_max_steps: 0
table_methods:
- sac_ae_continuous
- curl_continuous
scenarios:
- roundabout
- intersection5
seeds:
- 0
- 1
- 2
rl_steps: 45000
curriculum:
- vehicles: 0
  steps: 2000
- vehicles: 10
  steps: 7000
- vehicles: 50
  steps: 14000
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
eval_episodes: 30
aggressive:
  roundabout: 0.2
  intersection5: 0.5
  intersection4: 0.5
generalise: true
record: 1
workers: 2
snapshots: 5
select_episodes: 20
references:
- rule
- autopilot
- always_brake
rl_config: training/configs/cpu_drive.yaml
method_overrides:
  sac_ae_continuous:
    train_every: 4
    batch_size: 32
    agent:
      ae:
        encoder_lr: 0.0001
  curl_continuous:
    train_every: 4
    batch_size: 32
dataset: {}
vae_overrides: {}
rl_overrides: {}
eval_env: {}
latent_figures: false
description: 'SAC-AE and CURL with continuous acceleration (control ''accel'': one
  command in [-1, 1], the route tracker steers), trained and evaluated as the cpu
  profile''s agents: the CPU driving recipe (training/configs/cpu_drive.yaml), 45
  k decisions, the cpu profile''s curriculum, 3 seeds, one gradient step on 32 transitions
  per 4 decisions (the cpu profile''s pixel schedule), tables of 3 runs x 30 episodes
  on the same evaluation seeds; unlike the cpu profile''s published run, each agent
  keeps its last 5 snapshots and the tables evaluate the one chosen on validation
  seeds. No VAE, dataset or ablation.'
