# @package _global_
# The standard-PPO study: experiment=standard on the five MuJoCo v5 tasks x 3 values of U x seeds.
#   python recipes/ppo_ue.py -m experiment=standard_sweep
#   python recipes/ppo_ue.py -m experiment=standard_sweep seed='range(5,10)'     # seeds 5-9
#   python recipes/ppo_ue.py -m experiment=standard_sweep hydra/launcher=slurm_study   # on Slurm
# Re-launching skips finished runs and resumes unfinished ones (resume: auto); a failed run leaves
# a FAILED file and the sweep goes on.
defaults:
  - standard
  - override /hydra/launcher: joblib_cores   # joblib, n_jobs = the available cores

resume: auto
collector:
  workers: 1          # one core per run: the launcher runs one run per core
  envs: 8             # the one worker steps the 8 envs of experiment=standard
threads:
  collect: 1
  train: 1
compile:              # the study's training code, the same for seeds 0-9: the loss module and the
  loss: true          # policy compiled (Hopper, 2 runs side by side: 1,572 frames/s against 1,124
  policy: true        # eager), not experiment=standard's own default (docs/performance.md)
  step: false
  advantage: false

hydra:
  sweep:
    dir: results/mujoco-v5/runs
    # ^ the committed study, every run complete: a new study needs its own, hydra.sweep.dir=DIR
    subdir: ${hydra:runtime.choices.env}/u${ue.uncertainty}_seed${seed}
  sweeper:
    params:
      seed: range(5)    # outermost: a partial sweep covers every cell evenly
      env: hopper,walker2d,halfcheetah,ant,humanoid
      ue.uncertainty: 1.0,0.99,0.96
