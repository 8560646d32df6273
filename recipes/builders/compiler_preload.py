"""Preloaded by the forkserver that collector workers fork from (``recipes/ppo_ue.py``):
``torch.compile``'s default backend, loaded once in the server instead of at each worker's
first compiled call. Making a compiled callable loads inductor; nothing is compiled here.
Where ``torch.compile`` refuses this Python or platform, nothing is loaded and the server
starts as without it (a preload that raised would stop the server, and every run with workers)."""

import torch

try:
    torch.compile(lambda x: x)
except Exception:  # noqa: BLE001 - a torch whose Dynamo refuses this Python
    pass
