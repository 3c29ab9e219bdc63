scenario: roundabout
method: sac_ae
encoder: ''
vae_dir: docs/results/reproduce/cpu/vae
control: speed
aggressive: 0.2
hazard_scale: null
affordances:
- free
- trail
- stop
- speed
total_steps: 45000
num_envs: 1
seed: 2
lr: 0.00025
gamma: 0.97
hidden:
- 128
- 64
n_step: 1
double_dqn: true
reward_scale: 0.01
buffer_size: 100000
replay_memory_gb: 8.0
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
  features: 256
sac:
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
  target_entropy_ratio: 0.5
  critic_tau: 0.01
  encoder_tau: 0.05
  actor_update_freq: 2
  target_update_freq: 2
  ae:
    encoder_lr: 0.001
    decoder_lr: 0.001
    latent_lambda: 1.0e-06
    decoder_weight_lambda: 1.0e-07
    bits: 5
    update_freq: 1
  curl:
    crop: 56
    pad: 0
    encoder_lr: 0.001
    update_freq: 1
batch_size: 32
learning_starts: 2000
train_every: 4
target_update: 1000
eps_start: 1.0
eps_end: 0.05
eps_fraction: 0.3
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
save_replay: false
log_every: 1000
progress: true
torch_threads: 1
