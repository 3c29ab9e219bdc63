scenario: roundabout
method: curl_continuous
encoder: ''
vae_dir: runs/reproduce/baselines/vae
control: accel
aggressive: 0.2
hazard_scale: null
affordances:
- free
- trail
- stop
- speed
total_steps: 45000
num_envs: 1
executor: local
ray_address: ''
ray_encode: false
seed: 0
agent:
  cnn:
    channels:
    - 32
    - 64
    - 64
    kernels:
    - 8
    - 4
    - 3
    strides:
    - 4
    - 2
    - 1
    features: 50
  hidden:
  - 256
  - 256
  actor_lr: 0.001
  critic_lr: 0.001
  alpha_lr: 0.0001
  alpha_beta: 0.5
  init_alpha: 0.1
  critic_tau: 0.01
  encoder_tau: 0.05
  actor_update_freq: 2
  target_update_freq: 2
  target_q: min
  critic_loss: mse
  log_std_min: -10.0
  log_std_max: 2.0
  curl:
    crop: 56
    pad: 0
    encoder_lr: 0.001
    update_freq: 1
gamma: 0.97
n_step: 1
reward_scale: 0.01
buffer_size: 100000
replay_memory_gb: 8.0
batch_size: 32
learning_starts: 2000
train_every: 4
curriculum:
- vehicles: 0
  steps: 2000
  mix: []
- vehicles: 10
  steps: 7000
  mix: []
- vehicles: 50
  steps: 14000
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
