hydra:
  run:
    dir: outputs/${env.name}/u${ue.uncertainty}_seed${seed}_${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: results/window-walker2d/runs
    subdir: ${hydra:runtime.choices.env}/u${ue.uncertainty}_w${ue.window}_seed${seed}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: ${cores:}
    backend: null
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      seed: range(10)
      env: walker2d
      ue.uncertainty: '0.96'
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '%(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: null
  overrides:
    hydra:
    - hydra.mode=MULTIRUN
    task:
    - experiment=window_sweep
  job:
    name: ppo_ue
    chdir: false
    override_dirname: experiment=window_sweep
    id: ???
    num: ???
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/wt-window
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/wt-window/configs
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: window_sweep
      log: csv
      objective: clip_ppo
      env: walker2d
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: stdout
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib_cores
      hydra/output: default
  verbose: false
env:
  name: Walker2d-v5
  num_envs: ${per_worker:${collector.envs},${collector.workers}}
  max_episode_steps: 1000
  normalize_obs: true
loss:
  name: clip_ppo
  clip_epsilon: 0.2
  critic_coeff: 0.5
  entropy_coeff: 0.0
  normalize_advantage: true
logger:
  backend: csv
  project: torchrl_ue
seed: 0
resume: auto
device: auto
threads:
  collect: 1
  train: 1
compile:
  step: false
  advantage: false
  policy: true
  loss: true
  mode: null
collector:
  frames_per_batch: 2048
  total_frames: 1000000
  envs: 8
  workers: 1
ue:
  uncertainty: 0.96
  eps: 1.0e-08
  window: 4
policy:
  hidden:
  - 64
  - 64
  activation: tanh
  head_gain: 0.01
  distribution: normal
  std: learned
  log_std_init: 0.0
  log_std_end: -1.6
  annealing_frames: ${collector.total_frames}
critic:
  hidden:
  - 64
  - 64
  activation: tanh
optim:
  lr: 0.0003
  anneal_lr: true
  adam_eps: 1.0e-05
  epochs: 10
  minibatch_size: 64
  max_grad_norm: 0.5
advantage:
  gamma: 0.99
  lmbda: 0.95
eval:
  episodes: 20
  max_steps: 1000
  interval: 100000
  final_horizons: []
  workers: ${collector.workers}
  video: false
  video_steps: 500
  video_size: 480
checkpoint:
  interval: 100000
