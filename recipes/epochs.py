"""The epochs of an update: the order of the samples in each, and its minibatches."""

from __future__ import annotations

import torch


def epoch_orders(size: int, epochs: int, minibatch_size: int) -> list[torch.Tensor | None]:
    """One permutation of ``range(size)`` per epoch, drawn now from torch's global RNG, or
    ``None`` per epoch when a minibatch covers the batch (full-batch epochs draw nothing).

    Drawn up front so that the critic's epochs in another process
    (:class:`critic_process.CriticProcess`) see the same minibatches as the actor's.
    """
    if minibatch_size >= size:
        return [None] * epochs
    return [torch.randperm(size) for _ in range(epochs)]


def minibatches(flat, size: int, order: torch.Tensor | None = None):
    """One epoch: the whole batch as it is (no copy) when ``order`` is ``None``, else the slices
    of ``size`` samples of ``flat[order]``."""
    if order is None:
        yield flat
        return
    for idx in order.split(size):
        yield flat[idx]
