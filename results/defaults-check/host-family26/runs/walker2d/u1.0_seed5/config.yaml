env:
  name: Walker2d-v5
  num_envs: 4
  max_episode_steps: 1000
  normalize_obs: true
loss:
  name: clip_ppo
  clip_epsilon: 0.2
  critic_coeff: 0.5
  entropy_coeff: 0.0
  normalize_advantage: true
logger:
  backend: csv
  project: torchrl_ue
seed: 5
resume: auto
device: auto
threads:
  collect: 1
  train: 1
compile:
  step: true
  advantage: false
  policy: true
  loss: false
  mode: null
  narrow_guards: true
collector:
  frames_per_batch: 2048
  total_frames: 1000000
  envs: 8
  workers: 2
ue:
  uncertainty: 1.0
  eps: 1.0e-08
  window: 1
policy:
  hidden:
  - 64
  - 64
  activation: tanh
  head_gain: 0.01
  distribution: normal
  std: learned
  log_std_init: 0.0
  log_std_end: -1.6
  annealing_frames: 1000000
critic:
  hidden:
  - 64
  - 64
  activation: tanh
optim:
  lr: 0.0003
  anneal_lr: true
  adam_eps: 1.0e-05
  epochs: 10
  minibatch_size: 64
  max_grad_norm: 0.5
advantage:
  gamma: 0.99
  lmbda: 0.95
eval:
  episodes: 20
  max_steps: 1000
  interval: 100000
  final_horizons: []
  workers: 2
  video: false
  video_steps: 500
  video_size: 480
checkpoint:
  interval: 100000
