"""``torch.compile``'s default backend loaded before a process's first compile.

Making a compiled callable imports inductor (about 0.6 s of imports in a process that has
imported torch and TorchRL); nothing is compiled by loading it. Where ``torch.compile`` refuses
this Python or platform, nothing is loaded and the process goes on as without it.
"""

from __future__ import annotations

import threading

import torch


def load_backend() -> None:
    """Makes, and drops, a compiled callable of an identity function: ``torch.compile``'s
    default backend is then imported."""
    try:
        torch.compile(lambda x: x)
    except Exception:  # noqa: BLE001 - a torch whose Dynamo refuses this Python
        pass


def load_backend_in_thread() -> threading.Thread:
    """:func:`load_backend` in a thread of its own, started: for a process that waits on
    others meanwhile (a trainer whose collector's construction waits on its workers). Join it
    before the process makes its own compiled callables. Not a daemon thread, so a process
    that ends early waits for the imports to finish instead of leaving them half done."""
    thread = threading.Thread(target=load_backend, name="load-compiler-backend")
    thread.start()
    return thread
