"""The epochs of an update: the order of the samples in each, its minibatches, and the
gradients of each minibatch's loss (the optimizer's calls: :mod:`lean_optim`)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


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


def loss_and_gradients(loss_module, batch) -> TensorDictBase:
    """``loss_module``'s terms on ``batch``, detached, with the gradients of the sum of its
    ``loss_*`` terms added to the parameters' ``.grad``: in one pass without autograd's graph
    where the loss offers it (:meth:`~torchrl_ue.FusedClipPPOLoss.forward_backward`, the same
    gradients bit for bit), else ``forward`` then ``backward()``."""
    fused = getattr(loss_module, "forward_backward", None)
    if fused is not None:
        return fused(batch)
    terms = loss_module(batch)
    loss_sum(terms).backward()
    return terms.detach()


def loss_sum(terms: TensorDictBase) -> torch.Tensor:
    """The sum of the ``loss_*`` terms, in their order (no ``0 +`` node in a graph)."""
    losses = [v for k, v in terms.items() if k.startswith("loss_")]
    return sum(losses[1:], losses[0])
