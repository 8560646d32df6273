# @package _global_
# The threshold-with-memory study (docs/algorithm.md rule 15): experiment=standard_sweep's
# Walker2d runs at U = 0.96 with tau ranked over the last 4 batches' ratios, seeds 0-9, against
# the committed U = 0.96 (window 1) and U = 1 runs of results/mujoco-v5/runs/walker2d.
#   python recipes/ppo_ue.py -m experiment=window_sweep
#   python recipes/analysis/window_study.py results/window-walker2d/runs \
#       --baseline results/mujoco-v5/runs/walker2d --out results/window-walker2d
# The same training code and settings as the committed study's runs (one core per run, two
# side by side, compile.loss and compile.policy), so that the window is the only difference.
# Re-launching skips finished runs and resumes unfinished ones (resume: auto).
defaults:
  - standard_sweep

ue:
  uncertainty: 0.96
  # 4: two periods of PU's batch-to-batch alternation (lag-1 autocorrelation -0.26 for
  # Walker2d U = 0.96 here), so a high and a low batch always enter tau together; the pooled
  # batches are 1.5 batches older on average than batch k alone, 0.3 % of a 488-batch run
  window: 4

hydra:
  sweep:
    dir: results/window-walker2d/runs
    subdir: ${hydra:runtime.choices.env}/u${ue.uncertainty}_w${ue.window}_seed${seed}
  sweeper:
    params:
      seed: range(10)
      env: walker2d
      ue.uncertainty: 0.96
