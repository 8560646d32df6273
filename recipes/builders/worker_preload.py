"""What the forkserver that collector workers fork from imports before it forks them
(``recipes/ppo_ue.py`` sets it): first, Python's cyclic collector turned off for the imports;
the builders; pandas, which each worker's ``Collector`` imports (TorchRL's zero-filled buffers
go through tensordict's ``TensorDict.from_any``, which imports pandas wherever it is
installed); ``torch.compile``'s backend, which a worker's compiled policy loads at its first
compile; last, the server's heap frozen, so that no worker's full collection traverses what
the server imported, and the collector on again."""

WORKER_PRELOAD = [
    "recipes.builders.paused_preload",
    "recipes.builders.factories",
    "pandas",
    "recipes.builders.compiler_preload",
    "recipes.builders.frozen_preload",
]
