backend: wandb
project: torchrl_ue
