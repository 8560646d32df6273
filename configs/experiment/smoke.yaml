# @package _global_
# A run of a few seconds for tests and CI: the whole loop, tiny sizes.
env:
  max_episode_steps: 64
collector:
  envs: 2
  frames_per_batch: 256
  total_frames: 1024
  workers: 1
optim:
  epochs: 2
  minibatch_size: 128
eval:
  episodes: 2
  max_steps: 64
  interval: 512
checkpoint:
  interval: 512
policy:
  hidden: [16]
critic:
  hidden: [16]
