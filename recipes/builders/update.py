"""One gradient step of the recipe as one function: loss -> backward -> clip -> optimiser step.

Shaped like the update of TorchRL's sota ``ppo_mujoco.py``, so that ``torch.compile`` can take
it whole (``compile.step``): the loss's forward and backward, both gradient clips and Adam's
step are compiled together (Dynamo splits the graph at ``backward()``). Everything in it is a
stock part called through its public API: the configured TorchRL loss, ``Tensor.backward``,
``torch.nn.utils.clip_grad_norm_`` per network and ``torch.optim.Adam``.

A compiled optimiser step re-traces whenever a Python-float learning rate changes, so a run
that compiles the update and anneals the rate gives Adam a tensor learning rate and anneals it
in place (:func:`make_optimizer`, :func:`set_lr`); an eager run keeps the float.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
from tensordict import TensorDictBase

DIAGNOSTICS = ("kl_approx", "clip_fraction", "entropy")


def logged_terms(terms: TensorDictBase) -> dict[str, torch.Tensor]:
    """The loss terms and diagnostics the recipe logs, detached, one scalar each."""
    return {
        key: value.detach().mean()
        for key, value in terms.items()
        if key.startswith("loss_") or key in DIAGNOSTICS
    }


def make_optimizer(
    params: Iterable[torch.nn.Parameter], *, lr: float, eps: float, tensor_lr: bool
) -> torch.optim.Adam:
    """``Adam(fused=True)``; its learning rate a 0-d tensor when ``tensor_lr`` (a compiled step
    then reads the annealed rate instead of re-tracing for each new float)."""
    return torch.optim.Adam(params, lr=torch.tensor(lr) if tensor_lr else lr, eps=eps, fused=True)


def set_lr(optim: torch.optim.Optimizer, lr: float) -> None:
    """Sets every group's learning rate, in place where it is a tensor."""
    for group in optim.param_groups:
        if isinstance(group["lr"], torch.Tensor):
            group["lr"].fill_(lr)
        else:
            group["lr"] = lr


def make_update(
    loss_module: torch.nn.Module,
    optim: torch.optim.Optimizer,
    clip_groups: list[list[torch.nn.Parameter]],
    max_grad_norm: float,
) -> Callable[[TensorDictBase], tuple[torch.Tensor, dict[str, torch.Tensor]]]:
    """The recipe's gradient step on one minibatch.

    Returns ``update(batch) -> (loss, logged)``: the summed ``loss_*`` terms (detached) and
    :func:`logged_terms`. Gradients are clipped per network (one global norm would let the
    critic's gradient, on unnormalised returns, shrink the actor's step).
    """

    def update(batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        terms = loss_module(batch)
        loss = sum(value for key, value in terms.items() if key.startswith("loss_"))
        optim.zero_grad()
        loss.backward()
        for params in clip_groups:
            torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
        optim.step()
        return loss.detach(), logged_terms(terms)

    return update
