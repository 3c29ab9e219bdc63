scenario: roundabout
method: dqn_rec
encoder: ''
vae_dir: runs/cpu/vae
control: speed
aggressive: 0.2
hazard_scale: null
total_steps: 45000
num_envs: 1
seed: 1
lr: 0.00025
gamma: 0.97
hidden:
- 128
- 64
double_dqn: true
reward_scale: 0.01
buffer_size: 100000
batch_size: 64
learning_starts: 2000
train_every: 1
target_update: 1000
eps_start: 1.0
eps_end: 0.05
eps_fraction: 0.3
curriculum:
- vehicles: 0
  steps: 2000
- vehicles: 10
  steps: 7000
- vehicles: 50
  steps: 14000
- vehicles: 100
  steps: 0
curriculum_mode: steps
success_threshold: 0.5
success_window: 20
episode_length_s: null
env: {}
device: auto
checkpoint_every: 5000
save_replay: false
log_every: 1000
progress: true
torch_threads: 1
