"""One gradient step of the recipe: zero the gradients -> loss -> backward -> clip -> optimiser step.

Shaped like the update of TorchRL's sota ``ppo_mujoco.py``, the gradients zeroed first.
``compile.step`` compiles the gradient computation in it, the loss's forward and backward and
both gradient clips (Dynamo splits that graph at ``backward()``); ``zero_grad()`` and Adam's step
run eagerly around the compiled part, as Dynamo would run them anyway (it skips
``Optimizer.zero_grad`` and runs the fused Adam kernel eagerly; `docs/performance.md`).
Everything in it is a stock part called through its public API: the configured TorchRL loss,
``Tensor.backward``, ``torch.nn.utils.clip_grad_norm_`` per network and ``torch.optim.Adam``.

A compiled optimiser step re-traces whenever a Python-float learning rate changes, so a run
that compiles the update and anneals the rate gives Adam a tensor learning rate and anneals it
in place (:func:`make_optimizer`, :func:`set_lr`); an eager run keeps the float.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
from tensordict import TensorDictBase

DIAGNOSTICS = ("kl_approx", "clip_fraction", "entropy")


def minibatch_keys(loss_module) -> list:
    """The entries a TorchRL on-policy loss reads from a batch whose advantage is already
    computed: its ``in_keys`` and its ``advantage`` and ``value_target`` keys (``tensor_keys``),
    sorted so that every process gathers them in the same order."""
    tensor_keys = loss_module.tensor_keys
    keys = {*loss_module.in_keys, tensor_keys.advantage, tensor_keys.value_target}
    return sorted(keys, key=lambda key: (key,) if isinstance(key, str) else key)


def minibatches(flat: TensorDictBase, size: int, keys: list | None = None):
    """One epoch over ``flat``: the batch itself when ``size`` covers it; else one permutation,
    the batch gathered once in that order (only ``keys``, when given) and its consecutive
    ``size``-sample slices, views of that one copy.

    Each slice holds exactly what ``flat[idx]`` would for the same slice ``idx`` of the
    permutation, from the same single ``randperm`` draw per epoch, so a run's minibatches are
    those of indexing ``flat`` per step; gathering once saves a gather of every entry per step.
    """
    if size >= flat.numel():
        yield flat
        return
    source = flat if keys is None else flat.select(*keys)
    shuffled = source[torch.randperm(flat.numel(), device=flat.device)]
    # consecutive views; the last one shorter where size does not divide the batch
    yield from shuffled.split(size)


def logged_terms(terms: TensorDictBase) -> dict[str, torch.Tensor]:
    """The loss terms and diagnostics the recipe logs, detached, one scalar each."""
    return {
        key: value.detach().mean()
        for key, value in terms.items()
        if key.startswith("loss_") or key in DIAGNOSTICS
    }


def train_epochs(
    update: Callable[[TensorDictBase], tuple[torch.Tensor, dict[str, torch.Tensor]]],
    flat: TensorDictBase,
    *,
    epochs: int,
    minibatch_size: int,
    keys: list | None,
    check: Callable[[torch.Tensor], None],
) -> dict[str, float]:
    """``epochs`` passes of :func:`minibatches` over ``flat``, one ``update`` each; ``check``
    sees every step's loss (the recipe stops at a non-finite one). Returns each logged term's
    mean over the steps, read from the tensors once, after the epochs."""
    logged: dict[str, list[torch.Tensor]] = {}
    for _ in range(epochs):
        for batch in minibatches(flat, minibatch_size, keys):
            loss, terms = update(batch)
            check(loss)
            for key, value in terms.items():
                logged.setdefault(key, []).append(value)
    return {
        key: torch.stack(values).sum().item() / len(values)
        for key, values in sorted(logged.items())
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
    *,
    compile_kwargs: dict | None = None,
) -> Callable[[TensorDictBase], tuple[torch.Tensor, dict[str, torch.Tensor]]]:
    """The recipe's gradient step on one minibatch.

    Returns ``update(batch) -> (loss, logged)``: the summed ``loss_*`` terms (detached) and
    :func:`logged_terms`. Gradients are clipped per network (one global norm would let the
    critic's gradient, on unnormalised returns, shrink the actor's step). With
    ``compile_kwargs`` (``torch.compile``'s keyword arguments) the loss's forward, backward and
    clips are compiled; ``zero_grad()`` and ``optim.step()`` stay eager around them.
    """

    def gradients(batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        terms = loss_module(batch)
        loss = sum(value for key, value in terms.items() if key.startswith("loss_"))
        loss.backward()
        for params in clip_groups:
            torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
        return loss.detach(), logged_terms(terms)

    if compile_kwargs is not None:
        gradients = torch.compile(gradients, **compile_kwargs)

    def update(batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        optim.zero_grad()
        loss, logged = gradients(batch)
        optim.step()
        return loss, logged

    return update
