# @package _global_
# The standard-PPO study: experiment=standard on the five MuJoCo v5 tasks x 3 values of U x seeds.
#   python -m recipes.ppo_ue -m experiment=standard_sweep
#   python -m recipes.ppo_ue -m experiment=standard_sweep seed='range(5,10)'     # seeds 5-9
#   python -m recipes.ppo_ue -m experiment=standard_sweep hydra/launcher=submitit_slurm   # on Slurm
# Re-launching skips finished runs and resumes unfinished ones (resume: auto); a failed run leaves
# a FAILED file and the sweep goes on.
defaults:
  - standard
  - override /hydra/launcher: joblib

resume: auto
collector:
  workers: 1          # one core per run: the launcher runs one run per core
env:
  num_envs: 8         # the one worker steps the 8 envs that standard spreads over 2
threads:
  collect: 1
  train: 1
compile:              # measured on Hopper, 2 runs side by side: 1,572 frames/s compiled, 1,124 eager
  loss: true          # update 0.67 s per batch against 1.07 s
  policy: true        # collection 0.64 s per batch against 0.78 s

hydra:
  sweep:
    dir: results/mujoco-v5/runs
    subdir: ${hydra:runtime.choices.env}/u${ue.uncertainty}_seed${seed}
  sweeper:
    params:
      seed: range(5)    # outermost: a partial sweep covers every cell evenly
      env: hopper,walker2d,halfcheetah,ant,humanoid
      ue.uncertainty: 1.0,0.99,0.96
  launcher:
    n_jobs: 2
