# @package logger
backend: tensorboard
project: torchrl_ue
