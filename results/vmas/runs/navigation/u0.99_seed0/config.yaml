seed: 0
resume: auto
threads: 1
env:
  name: navigation
  n_agents: 3
  max_steps: 100
model:
  algorithm: mappo
  share_params: true
  hidden:
  - 64
  - 64
collector:
  frames_per_batch: 6000
  total_frames: 180000
optim:
  epochs: 10
  minibatch_size: 400
  lr: 0.0003
  max_grad_norm: 1.0
loss:
  clip_epsilon: 0.2
  entropy_coeff: 0.0001
  gamma: 0.99
  lmbda: 0.9
ue:
  gate: true
  uncertainty: 0.99
  eps: 1.0e-08
eval:
  episodes: 20
  interval: 60000
  max_steps: 100
checkpoint:
  interval: 30000
