"""Preloaded first by the forkserver that collector workers fork from (``recipes/ppo_ue.py``):
turns Python's cyclic collector off while the server imports the other preloads; the last one,
``recipes/builders/frozen_preload.py``, freezes what they imported and turns it on again
(:func:`recipes.builders.settle.resume_collections`), so every worker forks with it on. What
the paused collector saves: ``docs/performance.md``, *Start-up and warm-up*."""

import gc

gc.disable()
