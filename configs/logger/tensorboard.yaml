backend: tensorboard
project: torchrl_ue
