# cpu_speed.yaml at 90 k decisions + the headway reward term (-10 per metre at full shortfall)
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
  reward: {headway: -10.0}
