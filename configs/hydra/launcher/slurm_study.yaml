# The studies on Slurm, one single-core job per run (hydra-submitit-launcher):
#   python recipes/ppo_ue.py -m experiment=paper_sweep hydra/launcher=slurm_study \
#       hydra.launcher.partition=YOUR_PARTITION
#   python recipes/ppo_ue.py -m experiment=standard_sweep hydra/launcher=slurm_study \
#       hydra.launcher.timeout_min=600
# A job Slurm pre-empts, or one that reaches its time limit, receives USR2 signal_delay_s
# before the end; submitit then requeues it (at most max_num_timeout times for time limits)
# and the requeued job continues from its last checkpoint (the sweeps set resume=auto).
# Relaunching the same command skips finished runs and resumes the others.
defaults:
  - submitit_slurm
  - _self_

timeout_min: 120         # a run of either study took 9–41 min on one core here (results/*/RESULTS.md)
cpus_per_task: 1
tasks_per_node: 1
nodes: 1
mem_gb: 4
signal_delay_s: 120      # USR2 two minutes before the limit: time for the checkpoint to land
max_num_timeout: 3       # requeues after a time limit (pre-emptions do not count)
array_parallelism: 150   # the largest study has 150 runs
additional_parameters:
  requeue: true          # sbatch --requeue: a pre-empted job goes back to the queue
