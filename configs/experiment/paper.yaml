# @package _global_
# Table 1 of the paper: T = 1e6, T_u = 2048, T_e = 512, T'_e = 2048, 100 test episodes,
# clip 0.2, K = 80 epochs (full batch), log std annealed -0.1 -> -1.6, not learned.
env:
  max_episode_steps: 512
collector:
  frames_per_batch: 2048
  total_frames: 1_000_000
optim:
  epochs: 80
  minibatch_size: 2048
policy:
  std: scheduled
  log_std_init: -0.1
  log_std_end: -1.6
eval:
  episodes: 100
  max_steps: 2048
compile:   # the gradient step (docs/performance.md, "Where the time goes")
  step: true
  advantage: false   # GAE compiles in ~10 s with a recompile and saves ~4 ms an iteration
# clip epsilon 0.2 is the clip_ppo default (configs/objective/clip_ppo.yaml)
