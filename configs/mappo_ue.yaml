# PPO-UE in TorchRL's multi-agent PPO on VMAS: recipes/mappo_ue.py
#   python recipes/mappo_ue.py                          # MAPPO-UE on navigation, U = 0.96
#   python recipes/mappo_ue.py model.algorithm=ippo     # IPPO: each agent's critic sees its own observation
#   python recipes/mappo_ue.py ue.uncertainty=1.0       # plain MAPPO, exactly
#   python recipes/mappo_ue.py ue.gate=false            # TorchRL's MAPPO with no gate at all
# Shaped like TorchRL's sota-implementations/multiagent/mappo_ippo.py, at CPU sizes: 60 VMAS envs
# of 100 steps per batch, smaller networks and fewer epochs.
defaults:
  - _self_
  - override hydra/job_logging: stdout   # no log file: a rejected config leaves no trace

seed: 0
resume: false          # true | false | auto (resume if a checkpoint is there; skip a finished run)
threads: 2             # torch.set_num_threads for the whole run

env:
  name: navigation     # a VMAS scenario (vmas.scenarios)
  n_agents: 3
  max_steps: 100       # the episode length; one batch holds frames_per_batch / max_steps envs

model:
  algorithm: mappo     # mappo: a centralised critic (all agents' observations); ippo: per agent
  share_params: true   # one network for all agents (false: one per agent), actor and critic
  hidden: [64, 64]     # MultiAgentMLP's num_cells per layer, actor and critic, Tanh

collector:
  frames_per_batch: 6000
  total_frames: 180000

optim:
  epochs: 10
  minibatch_size: 400
  lr: 3.0e-4
  max_grad_norm: 1.0

loss:
  clip_epsilon: 0.2
  entropy_coeff: 1.0e-4
  gamma: 0.99
  lmbda: 0.9

ue:
  gate: true           # false: no gate and no scheduler (plain MAPPO, for comparison)
  uncertainty: 0.96
  eps: 1.0e-8
  window: 1            # batches tau is ranked over (docs/algorithm.md rule 15); 1: the paper's

eval:
  episodes: 20         # test episodes (deterministic policy), one VMAS env each
  interval: 60000
  max_steps: ${env.max_steps}

checkpoint:
  interval: 30000

hydra:
  run:
    dir: outputs/mappo_ue/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/mappo_ue/${now:%Y-%m-%d_%H-%M-%S}
    subdir: u${ue.uncertainty}_seed${seed}
  output_subdir: null   # the recipe saves the resolved config.yaml itself, after validation
  job:
    chdir: false
