"""Preloaded by the forkserver that collector workers fork from (``recipes/ppo_ue.py``):
``torch.compile``'s default backend (:func:`~recipes.builders.compiler_backend.load_backend`),
loaded once in the server instead of at each worker's first compiled call. Nothing is compiled
here; a preload that raised would stop the server, and every run with workers, so a torch whose
Dynamo refuses this Python loads nothing."""

from recipes.builders.compiler_backend import load_backend

load_backend()
