# PPO-UE training recipe (recipes/ppo_ue.py). Every tunable number lives here or in a group.
defaults:
  - env: walker2d
  - objective: clip_ppo   # the loss (cfg.loss): objective=clip_ppo | klpen_ppo | a2c | reinforce
  - log: csv              # the logger (cfg.logger): log=csv | tensorboard | wandb
  - _self_
  - experiment: paper
  - override hydra/job_logging: stdout   # no log file: a rejected config leaves no trace

seed: 0
resume: false          # true: continue hydra.run.dir from its checkpoint; auto: if there is one
device: auto           # models, GAE and the update: auto (cuda when present, else cpu) | cpu | cuda[:N];
                       # collection always runs on CPU workers, which get the weights after each update
threads:               # torch.set_num_threads per phase (docs/performance.md)
  collect: 1           # small per-step forwards: extra threads only cost
  train: ${cores:}     # the update: every core available to the process (2 on a 2-core machine)

compile:               # torch.compile, as in TorchRL's sota ppo_mujoco.py (docs/performance.md)
  step: false          # the gradient step: loss forward, backward, both clips (Adam's fused step stays eager)
  advantage: false     # the GAE module
  policy: false        # the collector's policy, on the entries it reads (recipes/builders/compiled_policy.py)
  loss: false          # the loss module's forward alone (inside compile.step: leave it false)
  mode: null           # torch.compile mode (null: the default)
  narrow_guards: true  # once each process's compiled code has met all its inputs (a worker: its first batch; the
                       # trainer: its second iteration), check only the guards between its traces (docs/performance.md)

collector:
  frames_per_batch: 2048     # T_u, the update interval
  total_frames: 1_000_000    # T
  envs: 32                   # environments over all workers: a batch is frames_per_batch / envs steps of each
  workers: ${workers:${collector.envs}}   # 1: Collector in-process; >1: MultiSyncCollector, one vector
                             # env of envs / workers each; default: the available cores, a divisor of envs

ue:
  uncertainty: 0.96          # U; 1.0 is plain PPO
  eps: 1.0e-8
  window: 1                  # batches tau is ranked over (docs/algorithm.md rule 15); 1: the paper's

policy:
  hidden: [64, 64]
  activation: tanh           # tanh | relu | elu
  head_gain: 1.0             # orthogonal gain of the action-mean layer
  distribution: normal       # normal | tanh_normal
  std: scheduled             # scheduled (the paper: annealed, not learned) | learned
  log_std_init: -0.1
  log_std_end: -1.6
  annealing_frames: ${collector.total_frames}

critic:
  hidden: [64, 64]
  activation: tanh

optim:
  lr: 3.0e-4
  anneal_lr: false
  adam_eps: 1.0e-5
  epochs: 80                 # K
  minibatch_size: 2048       # = frames_per_batch: full batch
  max_grad_norm: 0.5          # clip_grad_norm_ per network (actor, critic)

advantage:
  gamma: 0.99
  lmbda: 0.95

eval:
  episodes: 100
  max_steps: 2048            # T'_e, the test horizon
  interval: 200_000          # frames; there is always one at the end
  final_horizons: []         # extra test horizons evaluated once at the end, e.g. [1000]
  workers: ${collector.workers}   # processes for the test episodes (same returns for any number)
  video: false               # a clip of test episode 0 at each evaluation, through the logger
                             # (csv: logs/<project>/videos/*.mp4; needs pip install -e ".[video]")
  video_steps: 500           # the clip's length in steps (rendering is slow on a CPU: docs/performance.md)
  video_size: 480            # frame width and height in pixels

checkpoint:
  interval: 100_000          # frames; there is always one at the end

hydra:
  run:
    dir: outputs/${env.name}/u${ue.uncertainty}_seed${seed}_${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${env.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: u${ue.uncertainty}_seed${seed}
  output_subdir: null   # the recipe saves the resolved config.yaml itself, after validation
  job:
    chdir: false
