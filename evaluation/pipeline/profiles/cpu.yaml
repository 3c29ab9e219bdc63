# The paper's experiments reduced for a CPU: `make reproduce`, `python -m evaluation.pipeline --profile cpu`
# (the published run: docs/results/reproduce/cpu). Fields and their meaning: evaluation/pipeline/profiles.py (Profile);
# what is not set here is the field's default. The description is copied into the report.
name: cpu
description: >-
  The paper's protocol cut to about a working day on a 2-core CPU: a 20 k-frame dataset and the CPU VAE
  (ResNet-18 at 1/4 width, 8 epochs); 45 k decisions per agent (0.5 s each, 6.25 h simulated) for every
  method with the CPU driving recipe (training/configs/cpu_drive.yaml: speed control, headway term); 3
  seeds; the curves' agents are the tables' agents (speed control; the paper's charts use full control);
  the pixel methods (dqn_cnn_e2e, sac_ae, curl) train on the Nature-DQN schedule, one gradient step on 32
  transitions per 4 decisions, instead of one on 64 per decision (their CNN update is 87-95 % of their
  step; dqn_cnn_e2e ran at 8-9 decisions/s with 64 per 4 decisions beside three other jobs, about 1.5 h
  an agent, and a batch of 32 costs a third to a half of one of 64): 8 sampled transitions per stored one
  against the frozen-VAE methods' 64; tables of 3 runs x 30 episodes (the paper: x 100), run i = the
  agent of training seed i.
frames: 20000
vae_profile: cpu
vae_max_steps: 0
# Tables I-IV and Fig. 6, in the paper's order
table_methods: [dqn_cnn_e2e, sac_ae, curl, dqn_rec, ours]
# Fig. 5: the VAE's heads
ablation_methods: [dqn_rec, dqn_rec_plan, dqn_rec_pred, dqn_rec_plan_pred, ours]
# Fig. 8: ours on a half and a quarter of the dataset, beside dqn_rec and ours on all of it
fractions: {half: 0.5, quarter: 0.25}
fraction_method: ours
fraction_baselines: [dqn_rec]
scenarios: [roundabout, intersection5]
seeds: [0, 1, 2]
rl_steps: 45000
curriculum:
- {vehicles: 0, steps: 2000}
- {vehicles: 10, steps: 7000}
- {vehicles: 50, steps: 14000}
- {vehicles: 100, steps: 0}
num_envs: 1
jobs: 3
# the published run (docs/results/reproduce/cpu) evaluated each agent's last policy.pt: no snapshot selection
snapshots: 0
eval_runs: 3
eval_episodes: 30
rl_config: training/configs/cpu_drive.yaml
# the pixel methods on the Nature-DQN schedule (see the description)
method_overrides:
  dqn_cnn_e2e: {train_every: 4, batch_size: 32}
  sac_ae: {train_every: 4, batch_size: 32}
  curl: {train_every: 4, batch_size: 32}
