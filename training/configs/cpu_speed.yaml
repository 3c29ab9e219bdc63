# CPU-profile DQN agent for the paper's tables (speed control), sized for a 2-core laptop:
# 40 k decisions (0.5 s each = 20 k simulated seconds), one SUMO process per run (two runs side by side).
control: speed
total_steps: 40000
num_envs: 1
torch_threads: 1
curriculum:
  - {vehicles: 0, steps: 2000}
  - {vehicles: 10, steps: 6000}
  - {vehicles: 50, steps: 12000}
  - {vehicles: 100, steps: 0}
checkpoint_every: 5000
