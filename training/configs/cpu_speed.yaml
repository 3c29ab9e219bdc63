# CPU-profile DQN agent for the paper's tables (speed control), sized for a 2-core laptop:
# 45 k decisions (0.5 s each = 22.5 k simulated seconds), one SUMO process per run (two runs side by side).
control: speed
total_steps: 45000
num_envs: 1
torch_threads: 1
lr: 0.00025
curriculum:
  - {vehicles: 0, steps: 2000}
  - {vehicles: 10, steps: 7000}
  - {vehicles: 50, steps: 14000}
  - {vehicles: 100, steps: 0}
checkpoint_every: 5000
