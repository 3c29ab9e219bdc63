# The CPU recipe of the best agents measured here (docs/results/agents, sections 12-16): speed control,
# 90 k decisions (45 k simulated seconds), the headway reward term, one SUMO process per run.
# With METHOD=ours_aff it gave, on intersection5 at 100 vehicles (50 % aggressive, 3 seeds x 100 evaluation
# episodes): crash 9.0 +- 2.4 %, success 87.3 +- 3.3 %, red light 12.7 +- 3.3 %; on the roundabout
# (20 % aggressive): crash 14.7 +- 5.2 %, success 72.0 +- 11.4 %. About 50 min per run on 2 cores.
#   make train-rl METHOD=ours_aff RL_CONFIG=training/configs/cpu_drive.yaml
control: speed
total_steps: 90000
num_envs: 1
torch_threads: 1
lr: 0.00025
curriculum:
  - {vehicles: 0, steps: 2000}
  - {vehicles: 10, steps: 7000}
  - {vehicles: 50, steps: 14000}
  - {vehicles: 100, steps: 0}
checkpoint_every: 5000
env:
  reward: {headway: -10.0, idle: -5.0}
