# @package logger
backend: csv
project: torchrl_ue
