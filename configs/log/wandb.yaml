# @package logger
backend: wandb
project: torchrl_ue
