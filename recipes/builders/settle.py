"""A training process once its start-up is over: what it built lives as long as it does.

After start-up a trainer or collector worker holds hundreds of thousands of objects that live
as long as the process (the modules of torch, TorchRL and the envs, the models, Dynamo's and
inductor's compiled graphs). Python's cyclic collector traverses all of them in each full
(generation-2) collection, a pause that stalls the batch it falls in
(``docs/performance.md``). ``gc.freeze()`` moves the objects that exist into a permanent
generation that later collections skip; whatever the run makes afterwards is collected as
before, and frozen objects are still freed when their last reference goes.

A collector worker's compiled policy has, by the end of its first batch, been traced for
every input it will get: the first step's (the env's reset) and every later step's (the same
keys, shapes and dtypes each step, partial resets written in place). From then on Dynamo's
guard checks on each call only re-confirm that, so a worker may evaluate just the guards that
tell its traces apart (``torch.compiler.set_stance(skip_guard_eval_unsafe=True)``, whose
documentation states exactly this condition: warmed up on all the inputs, no recompilation
needed afterwards). Not in a process that compiles anything else: the recipe's gradient step
re-traces under it (``docs/performance.md``).
"""

from __future__ import annotations

import gc

import torch


def freeze_heap() -> None:
    """Collects what start-up left behind, then freezes every object that remains."""
    gc.collect()
    gc.freeze()


def narrow_compiled_guards() -> None:
    """From now on this process's compiled code checks only the guards that choose between
    its traces (``torch.compiler.set_stance``'s ``skip_guard_eval_unsafe``)."""
    torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)


class SettleOnce:
    """:func:`freeze_heap` at the first call, and with ``narrow_guards``
    :func:`narrow_compiled_guards`; nothing afterwards.

    As a collector's ``post_collect_hook`` it runs after the first batch of each process it runs
    in (each worker gets its own copy; by then the worker has built its env and traced its
    policy); the trainer calls its own after its first iteration.

    Args:
        narrow_guards (bool, optional): for a collector worker that compiles its policy and
            nothing else. Defaults to ``False``.
    """

    def __init__(self, *, narrow_guards: bool = False) -> None:
        self.narrow_guards = narrow_guards
        self.done = False

    def __call__(self, batch) -> None:
        if not self.done:
            self.done = True
            freeze_heap()
            if self.narrow_guards:
                narrow_compiled_guards()
