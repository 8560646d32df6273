"""Preloaded by the forkserver that collector workers fork from (``recipes/ppo_ue.py``):
``torch.compile``'s default backend, loaded once in the server instead of at each worker's
first compiled call. Making a compiled callable loads inductor; nothing is compiled here."""

import torch

torch.compile(lambda x: x)
