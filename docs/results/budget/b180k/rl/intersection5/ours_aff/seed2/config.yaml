scenario: intersection5
method: ours_aff
encoder: ''
vae_dir: runs/budget/b180k/vae
control: speed
aggressive: 0.5
hazard_scale: null
affordances:
- free
- trail
- stop
- speed
total_steps: 180000
num_envs: 1
executor: local
ray_address: ''
ray_encode: false
seed: 2
agent:
  lr: 0.00025
  hidden:
  - 128
  - 64
  double_dqn: true
  target_update: 1000
  eps_start: 1.0
  eps_end: 0.05
  eps_fraction: 0.3
gamma: 0.97
n_step: 1
reward_scale: 0.01
buffer_size: 100000
replay_memory_gb: 8.0
batch_size: 64
learning_starts: 2000
train_every: 1
curriculum:
- vehicles: 0
  steps: 8000
  mix: []
- vehicles: 10
  steps: 28000
  mix: []
- vehicles: 50
  steps: 56000
  mix: []
- vehicles: 100
  steps: 0
  mix: []
curriculum_mode: steps
success_threshold: 0.5
success_window: 20
episode_length_s: null
env:
  reward:
    headway: -10.0
device: auto
checkpoint_every: 5000
checkpoint_every_s: 300.0
save_replay: false
keep_snapshots: 5
log_every: 1000
progress: true
overlap: true
torch_threads: 1
