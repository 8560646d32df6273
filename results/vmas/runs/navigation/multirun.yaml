hydra:
  run:
    dir: outputs/mappo_ue/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: results/vmas/runs/navigation
    subdir: u${ue.uncertainty}_seed${seed}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 2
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
    params: null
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
    - hydra/launcher=joblib
    - hydra.launcher.n_jobs=2
    - hydra.sweep.dir=results/vmas/runs/navigation
    - hydra.mode=MULTIRUN
    task:
    - seed=range(10)
    - ue.uncertainty=1.0,0.99,0.96
    - threads=1
    - resume=auto
  job:
    name: mappo_ue
    chdir: false
    override_dirname: resume=auto,seed=range(10),threads=1,ue.uncertainty=1.0,0.99,0.96
    id: ???
    num: ???
    config_name: mappo_ue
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
    cwd: /work/study
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/study/configs
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: stdout
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib
      hydra/output: default
  verbose: false
seed: 0
resume: auto
threads: 1
env:
  name: navigation
  n_agents: 3
  max_steps: 100
model:
  algorithm: mappo
  share_params: true
  hidden:
  - 64
  - 64
collector:
  frames_per_batch: 6000
  total_frames: 180000
optim:
  epochs: 10
  minibatch_size: 400
  lr: 0.0003
  max_grad_norm: 1.0
loss:
  clip_epsilon: 0.2
  entropy_coeff: 0.0001
  gamma: 0.99
  lmbda: 0.9
ue:
  gate: true
  uncertainty: 0.96
  eps: 1.0e-08
eval:
  episodes: 20
  interval: 60000
  max_steps: ${env.max_steps}
checkpoint:
  interval: 30000
