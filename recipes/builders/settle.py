"""A training process once its start-up is over: what it built lives as long as it does.

After start-up a trainer or collector worker holds hundreds of thousands of objects that live
as long as the process (the modules of torch, TorchRL and the envs, the models, Dynamo's and
inductor's compiled graphs). Python's cyclic collector traverses all of them in each full
(generation-2) collection, a pause that stalls the batch it falls in
(``docs/performance.md``). ``gc.freeze()`` moves the objects that exist into a permanent
generation that later collections skip; whatever the run makes afterwards is collected as
before, and frozen objects are still freed when their last reference goes.

Compiled code, once it has met every input its process will give it, needs its guards only to
choose between its traces: a collector worker's policy after the worker's first batch (the first
step's input, the env's reset, and every later step's: the same keys, shapes and dtypes, partial
resets written in place), the trainer's gradient step (and GAE, which re-traces at the second
batch) after its second iteration (the same minibatch shapes every epoch, the learning rate and
the weights changed in place). From then on such a process may evaluate just the guards that
tell its traces apart (``torch.compiler.set_stance(skip_guard_eval_unsafe=True)``, whose
documentation states this very condition: warmed up on all the inputs, no recompilation needed
afterwards); ``tests/test_settle.py`` and ``tests/test_recipe.py`` check that runs with and
without it are the same bit for bit.
"""

from __future__ import annotations

import gc

import torch


def freeze_heap() -> None:
    """Freezes every object the process holds, without a collection first: a full collection
    there traverses the whole heap (0.3-0.5 s, in a collector worker on the way to its first
    batch) to free a few thousand unreachable objects (in ``experiment=standard`` 3,904 in a
    worker and 9,403 in the trainer, in the main job 20 and 18,955; the resident memory the
    same after), which stay in the frozen generation instead (``docs/performance.md``)."""
    gc.freeze()


def resume_collections() -> None:
    """The end of a process's start-up imports, begun with ``gc.disable()``: the imported heap
    frozen (:func:`freeze_heap`), then Python's cyclic collector on again for what the process
    makes from now on.

    While torch, TorchRL, Hydra and the envs are imported, the collector would otherwise run
    every few hundred allocations and, in each full collection, traverse the whole heap the
    imports have built so far, again and again: about a quarter of the imports' CPU time
    (``docs/performance.md``, *Start-up and warm-up*). Each app and the collector workers'
    forkserver (``recipes/builders/paused_preload.py``) import with it off and call this after."""
    freeze_heap()
    gc.enable()


def narrow_compiled_guards():
    """From now on this process's compiled code checks only the guards that choose between
    its traces (``torch.compiler.set_stance``'s ``skip_guard_eval_unsafe``; a recompilation
    under it raises). Returns the stance as a context manager whose exit restores the one
    before."""
    return torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)


class SettleOnce:
    """:func:`freeze_heap` at the first call, and with ``narrow_guards``
    :func:`narrow_compiled_guards`; nothing afterwards.

    As a collector's ``post_collect_hook`` it runs after the first batch of each process it runs
    in (each worker gets its own copy; by then the worker has built its env and traced its
    policy); the trainer calls its own after its second iteration.

    As a context manager it restores, on exit, the compiler stance it found: a run that
    narrowed the guards leaves none narrowed for what its process compiles next (the next job
    of a sweep run in one process).

    Args:
        narrow_guards (bool, optional): for a process whose compiled code has, by the call,
            met every input it will get. Defaults to ``False``.
    """

    def __init__(self, *, narrow_guards: bool = False) -> None:
        self.narrow_guards = narrow_guards
        self.done = False
        self._stance = None  # the narrowed stance, to exit

    def __call__(self, batch) -> None:
        if not self.done:
            self.done = True
            freeze_heap()
            if self.narrow_guards:
                self._stance = narrow_compiled_guards()

    def __enter__(self) -> SettleOnce:
        return self

    def __exit__(self, *exc) -> None:
        stance, self._stance = self._stance, None
        if stance is not None:
            stance.__exit__(*exc)
