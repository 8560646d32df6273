"""Preloaded last by the forkserver that collector workers fork from (``recipes/ppo_ue.py``):
freezes the server's heap once the other preloads are imported (:func:`settle.freeze_heap`,
what Python's ``gc`` documentation advises for a process that forks without exec), then turns
on again the cyclic collector that ``recipes/builders/paused_preload.py`` turned off
(:func:`settle.resume_collections`): every worker forks with it on.

Every worker forked from the server then holds the imported modules (torch, TorchRL, the envs,
inductor) in the permanent generation, which its full collections skip. Without it, the first
full collection of each worker fell in its first batch and traversed that whole inherited heap
(`docs/performance.md`, *Start-up and warm-up*)."""

from recipes.builders.settle import resume_collections

resume_collections()
