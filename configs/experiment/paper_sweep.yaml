# @package _global_
# The paper's sensitivity study: Walker2d-v5, Table 1 settings, 6 values of U x 10 seeds.
#   python recipes/ppo_ue.py -m experiment=paper_sweep
#   python recipes/ppo_ue.py -m experiment=paper_sweep hydra/launcher=slurm_study   # on Slurm
# Re-launching skips finished runs and resumes unfinished ones (resume: auto).
defaults:
  - paper
  - override /hydra/launcher: joblib_cores   # joblib, n_jobs = the available cores

resume: auto
collector:
  workers: 1          # one core per run: the launcher runs one run per core
  envs: 16            # stepped by that one worker
threads:
  collect: 1
  train: 1
compile:              # the study's training code for every seed: eager, whatever experiment=paper's
  step: false         # own default is
  advantage: false
  policy: false
  loss: false
eval:
  interval: 1_000_000   # the paper reports the final test return only
  final_horizons: [1000]   # also the standard 1,000-step horizon, to compare with published PPO

hydra:
  sweep:
    dir: results/walker2d-paper/runs-stock   # the current code's sweep (runs/: the earlier code's)
    # ^ the committed study, every run complete: a new study needs its own, hydra.sweep.dir=DIR
    subdir: u${ue.uncertainty}_seed${seed}
  sweeper:
    params:
      seed: range(10)   # outermost: a partial sweep covers every U evenly
      ue.uncertainty: 0.8,0.9,0.96,0.98,0.99,1.0
