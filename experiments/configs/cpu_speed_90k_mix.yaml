# CPU-profile DQN agent for the paper's tables (speed control), sized for a 2-core laptop:
# 90 k decisions; the last stage draws each episode's traffic from 10, 50 or 100 vehicles (mixed density)
control: speed
total_steps: 90000
num_envs: 1
torch_threads: 1
lr: 0.00025
curriculum:
  - {vehicles: 0, steps: 2000}
  - {vehicles: 10, steps: 7000}
  - {vehicles: 50, steps: 14000}
  - {vehicles: 100, steps: 0, mix: [10, 50, 100]}
checkpoint_every: 5000
