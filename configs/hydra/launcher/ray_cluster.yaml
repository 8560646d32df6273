# A sweep on a running Ray cluster, one run per Ray task of one CPU (the Hydra Ray launcher,
# from the `ray` extra):
#   ray get-auth-token --generate                        # Ray 2.61's token (~/.ray/auth_token)
#   ray start --head --num-cpus=16                       # or a cluster you already have
#   python recipes/ppo_ue.py -m experiment=paper_sweep hydra/launcher=ray_cluster
#   python recipes/ppo_ue.py -m experiment=paper_sweep hydra/launcher=ray_cluster \
#       hydra.launcher.ray.init.address=HEAD_IP:6379     # a cluster on other machines
# ray.init here reads the token as `ray start` does: RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH, else
# ~/.ray/auth_token (RAY_AUTH_MODE=disabled: no token, for a cluster only you can reach).
# Each run writes to hydra.sweep.dir on the node that runs it: on several nodes, make that a
# shared filesystem. Re-launching skips finished runs and resumes unfinished ones (resume=auto).
defaults:
  - ray
  - _self_

ray:
  init:
    address: ${oc.env:RAY_ADDRESS,auto}   # auto: the cluster `ray start` left on this machine
    log_to_driver: false                  # each run's progress bar stays in its own log
    object_store_memory: null             # the cluster's own (the launcher's default, for a
                                          # Ray it starts itself, is refused by a running one)
  remote:
    num_cpus: 1          # the study's runs are one-core runs (collector.workers=1, threads 1)
    max_retries: 0       # a run that failed left its FAILED marker; it is not run again
