# PPO-UE through TorchRL's PPOTrainer (recipes/ppo_ue_trainer.py): Walker2d-v5, U = 0.96, the
# standard PPO MuJoCo numbers the trainer can express (2,048 frames a batch, 10 epochs of
# 64-sample minibatches drawn without replacement, Adam 3e-4, clip 0.2, GAE 0.99 / 0.95).
# trainer=ppo_ue | a2c_ue | reinforce_ue come from torchrl_ue.trainers (Hydra's ConfigStore).
defaults:
  - trainer: ppo_ue
  - _self_
  - override hydra/job_logging: stdout   # no log file: a refused start leaves no trace

resume: false               # true: continue hydra.run.dir from its trainer.pt; auto: if it has one

env:
  name: Walker2d-v5
  num_envs: 8
  max_episode_steps: 1000
frames_per_batch: 2048
minibatch_size: 64

policy:                     # the recipe's actor and critic (recipes/builders/factories.make_actor_for)
  hidden: [64, 64]
  activation: tanh
  head_gain: 0.01
  distribution: normal
  std: learned
  log_std_init: 0.0
  log_std_end: 0.0
  annealing_frames: ${trainer.total_frames}
critic:
  hidden: [64, 64]
  activation: tanh

test:                       # deterministic test episodes (recipes/evaluation/trainer_hooks.TestEpisodes)
  interval: 100_000         # frames; there is always one after the last batch
  episodes: 10
  max_steps: ${env.max_episode_steps}

trainer:
  uncertainty: 0.96
  window: 1                          # batches tau is ranked over; 1: the paper's rule
  eps: 1.0e-8
  total_frames: 1_000_000
  num_epochs: 10
  optim_steps_per_batch: 32          # frames_per_batch / minibatch_size
  clip_grad_norm: true
  clip_norm: 0.5
  gamma: 0.99
  lmbda: 0.95
  progress_bar: true
  seed: 0
  log_interval: 10_000
  save_trainer_interval: 100_000
  save_trainer_file: ${hydra:runtime.output_dir}/trainer.pt
  hooks:                             # the recipe's train_return and test_return_mean
    - _target_: recipes.evaluation.trainer_hooks.EpisodeReturns
    - _target_: recipes.evaluation.trainer_hooks.TestEpisodes
      env_name: ${env.name}
      episodes: ${test.episodes}
      max_steps: ${test.max_steps}
      interval: ${test.interval}
      seed: ${trainer.seed}
      run_dir: ${hydra:runtime.output_dir}
  actor_network:
    _target_: recipes.builders.factories.make_actor_for
    _partial_: true
    env_name: ${env.name}
    max_episode_steps: ${env.max_episode_steps}
    policy_cfg: ${policy}
  critic_network:
    _target_: recipes.builders.factories.make_critic_for
    _partial_: true
    env_name: ${env.name}
    max_episode_steps: ${env.max_episode_steps}
    critic_cfg: ${critic}
  collector:
    _target_: torchrl.collectors.Collector
    _partial_: true
    create_env_fn:
      _target_: recipes.builders.factories.make_env
      _partial_: true
      name: ${env.name}
      num_envs: ${env.num_envs}
      max_episode_steps: ${env.max_episode_steps}
      seed: ${trainer.seed}
    frames_per_batch: ${frames_per_batch}
    total_frames: ${trainer.total_frames}
    auto_register_policy_transforms: false
  loss_module:
    _target_: torchrl.objectives.ClipPPOLoss
    _partial_: true
    clip_epsilon: 0.2
    critic_coeff: 0.5
    entropy_bonus: false
    loss_critic_type: l2
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 3.0e-4
    eps: 1.0e-5
  replay_buffer:
    _target_: torchrl.data.TensorDictReplayBuffer
    storage:
      _target_: torchrl.data.LazyTensorStorage
      max_size: ${frames_per_batch}
    sampler:
      _target_: torchrl.data.SamplerWithoutReplacement
    batch_size: ${minibatch_size}
  logger:
    _target_: torchrl.record.loggers.CSVLogger
    exp_name: ppo_ue_trainer
    log_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/trainer/${env.name}/u${trainer.uncertainty}_seed${trainer.seed}_${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null   # the app saves the resolved config.yaml itself, once a start is accepted
  job:
    chdir: false
