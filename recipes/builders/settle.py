"""A training process's long-lived heap, out of Python's full garbage collections.

After start-up a trainer or collector worker holds hundreds of thousands of objects that live
as long as the process (the modules of torch, TorchRL and the envs, the models, Dynamo's and
inductor's compiled graphs). Python's cyclic collector traverses all of them in each full
(generation-2) collection, a pause that stalls the batch it falls in
(``docs/performance.md``). ``gc.freeze()`` moves the objects that exist into a permanent
generation that later collections skip; whatever the run makes afterwards is collected as
before, and frozen objects are still freed when their last reference goes.
"""

from __future__ import annotations

import gc


def freeze_heap() -> None:
    """Collects what start-up left behind, then freezes every object that remains."""
    gc.collect()
    gc.freeze()


class SettleOnce:
    """:func:`freeze_heap` at the first call, nothing afterwards. As a collector's
    ``post_collect_hook`` it runs after the first batch of each process it runs in (each worker
    gets its own copy; by then the worker has built its env and compiled its policy); the
    trainer calls its own after its first iteration."""

    def __init__(self) -> None:
        self.done = False

    def __call__(self, batch) -> None:
        if not self.done:
            self.done = True
            freeze_heap()
