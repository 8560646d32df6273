backend: csv
project: torchrl_ue
