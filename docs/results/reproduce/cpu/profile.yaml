name: cpu
frames: 20000
vae_profile: cpu
vae_max_steps: 0
table_methods:
- dqn_cnn_e2e
- sac_ae
- curl
- dqn_rec
- ours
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
ablation_methods:
- dqn_rec
- dqn_rec_plan
- dqn_rec_pred
- dqn_rec_plan_pred
- ours
fractions:
  half: 0.5
  quarter: 0.25
control: speed
curve_control: speed
num_envs: 1
jobs: 3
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
references:
- rule
- autopilot
- always_brake
rl_config: training/configs/cpu_drive.yaml
method_overrides:
  dqn_cnn_e2e:
    train_every: 4
    batch_size: 32
  sac_ae:
    train_every: 4
    batch_size: 32
  curl:
    train_every: 4
    batch_size: 32
dataset: {}
vae_overrides: {}
rl_overrides: {}
eval_env: {}
latent_figures: true
description: 'The paper''s protocol cut to about a working day on a 2-core CPU: a
  20 k-frame dataset and the CPU VAE (ResNet-18 at 1/4 width, 8 epochs); 45 k decisions
  per agent (0.5 s each, 6.25 h simulated) for every method with the CPU driving recipe
  (training/configs/cpu_drive.yaml: speed control, headway term); 3 seeds; the curves''
  agents are the tables'' agents (speed control; the paper''s charts use full control);
  the pixel methods (dqn_cnn_e2e, sac_ae, curl) train on the Nature-DQN schedule,
  one gradient step on 32 transitions per 4 decisions, instead of one on 64 per decision
  (their CNN update is 87-95 % of their step; dqn_cnn_e2e ran at 8-9 decisions/s with
  64 per 4 decisions beside three other jobs, about 1.5 h an agent, and a batch of
  32 costs a third to a half of one of 64): 8 sampled transitions per stored one against
  the frozen-VAE methods'' 64; tables of 3 runs x 30 episodes (the paper: x 100),
  run i = the agent of training seed i.'
