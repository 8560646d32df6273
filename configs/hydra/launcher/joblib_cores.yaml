# The studies' default launcher: joblib on this machine, one run per available core.
# Another launcher (hydra/launcher=ray_cluster, slurm_study, submitit_local, joblib) replaces
# this whole node, so none of its keys reaches the others.
defaults:
  - joblib
  - _self_

n_jobs: ${cores:}
