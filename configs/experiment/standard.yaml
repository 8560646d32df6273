# @package _global_
# The standard PPO MuJoCo settings (Schulman et al. 2017, as in CleanRL's ppo_continuous_action.py
# and TorchRL's sota ppo_mujoco.py), for any env=<task>:
# 2,048 frames per update, 10 epochs of 64-sample minibatches, Adam 3e-4 annealed linearly to 0,
# clip 0.2 (configs/objective/clip_ppo.yaml), gamma 0.99, lambda 0.95, a learned state-independent
# log std (init 0), value coefficient 0.5, no entropy bonus, grad norm 0.5, observation
# normalisation, the task's own 1,000-step limit, 1M frames; 20 deterministic test episodes at
# 1,000 steps every 100k frames and at the end.
env:
  max_episode_steps: 1000
collector:
  frames_per_batch: 2048
  total_frames: 1_000_000
  # 8 envs share the 2,048 frames (2 workers x 4 on a 2-core machine): 256-step segments per env
  # and batch. The references step 1 env for 2,048 steps (whole episodes inside a batch, GAE
  # bootstrapped less often); more envs per batch cut trajectories shorter but amortise
  # TorchRL's per-step cost.
  envs: 8
optim:
  lr: 3.0e-4
  anneal_lr: true
  adam_eps: 1.0e-5
  epochs: 10
  minibatch_size: 64
  max_grad_norm: 0.5
policy:
  std: learned
  log_std_init: 0.0
  head_gain: 0.01          # CleanRL's small policy head
  distribution: normal
advantage:
  gamma: 0.99
  lmbda: 0.95
loss:
  clip_epsilon: 0.2
  critic_coeff: 0.5
  entropy_coeff: 0.0
eval:
  episodes: 20
  max_steps: 1000
  interval: 100_000
threads:
  train: 1   # 64-sample steps: a second thread costs more than it brings (docs/performance.md)
compile:   # the gradient step and the collector's policy: the fastest whole 1M-frame run
  step: true   # (docs/performance.md, "Where the time goes")
  advantage: false   # GAE compiles in ~10 s with a recompile and saves ~4 ms an iteration
  policy: true
