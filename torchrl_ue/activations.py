"""A faster ``tanh`` for CPU training.

Which CPU kernel is faster depends on the CPU. On AMD EPYC (AVX-512, torch 2.13) one
``torch.tanh`` of a 2,048 x 64 float32 tensor costs ~0.65 ms on one thread against ~0.1 ms
for ``torch.sigmoid``, so the tanh activations of two 64 x 64 MLPs were ~40 % of a
full-batch PPO epoch (``benchmarks/update.py``); on Intel Xeon (Sapphire Rapids class)
``torch.tanh`` takes 37 us and the sigmoid form ~90 us. :func:`fast_tanh` computes tanh
either as ``2 * sigmoid(2 x) - 1`` (within 2e-7 of ``torch.tanh`` in float32, exact in real
arithmetic, back-propagated with the derivative ``1 - tanh^2`` of its own output) or as
``torch.tanh``, whichever :func:`tanh_kernel` measured to be faster in this process.
"""

from __future__ import annotations

import os
import time

import torch
from torch import nn

__all__ = ["FastTanh", "fast_tanh", "set_tanh_kernel", "tanh_kernel"]

KERNELS = ("sigmoid", "torch")
ENV_VAR = "TORCHRL_UE_TANH_KERNEL"  # sigmoid | torch | auto (the default)
_kernel: str | None = None


def tanh_kernel() -> str:
    """``"sigmoid"`` or ``"torch"``: the tanh kernel :func:`fast_tanh` uses in this process.

    Decided on first use: ``$TORCHRL_UE_TANH_KERNEL`` if set to a kernel's name, else
    measured (~2-20 ms, once): the sigmoid form is taken only where it beats ``torch.tanh``
    by a clear margin (25 %), so that a noisy measurement does not flip the choice between
    runs on one machine. The two agree within 2e-7; pin one for bitwise repeatable runs.
    """
    global _kernel
    if _kernel is None:
        forced = os.environ.get(ENV_VAR, "auto")
        if forced not in (*KERNELS, "auto"):
            raise ValueError(f"${ENV_VAR} must be one of sigmoid, torch, auto; got {forced!r}.")
        _kernel = forced if forced != "auto" else _fastest_kernel()
    return _kernel


def set_tanh_kernel(name: str) -> None:
    """Pins the kernel (``"sigmoid"``, ``"torch"``), or ``"auto"`` to measure again on next use."""
    global _kernel
    if name not in (*KERNELS, "auto"):
        raise ValueError(f"tanh kernel must be one of sigmoid, torch, auto; got {name!r}.")
    _kernel = None if name == "auto" else name


def _fastest_kernel(rounds: int = 15) -> str:
    # deterministic input: the first call may come inside a vmap, where random ops are refused
    x = torch.linspace(-4.0, 4.0, 2048 * 64).reshape(2048, 64)
    best = {"sigmoid": float("inf"), "torch": float("inf")}
    for _ in range(rounds):  # alternated, best of each: robust to a busy machine
        for name, fn in (("sigmoid", _sigmoid_tanh), ("torch", torch.tanh)):
            start = time.perf_counter()
            fn(x)
            best[name] = min(best[name], time.perf_counter() - start)
    return "sigmoid" if best["sigmoid"] < 0.8 * best["torch"] else "torch"


class _SigmoidTanh(torch.autograd.Function):
    # ctx-in-forward style on purpose: with a separate setup_context, Function.apply binds
    # arguments through inspect.signature on every call (~30 us, more than the kernel itself
    # on a collector's small batches)
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = _sigmoid_tanh(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


def _sigmoid_tanh(x: torch.Tensor) -> torch.Tensor:
    return torch.sigmoid(x * 2).mul_(2).sub_(1)


def fast_tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x)`` through the faster kernel on this CPU (:func:`tanh_kernel`); differentiable.

    With the sigmoid kernel and without autograd (``torch.no_grad()``, inference mode, or an
    input that needs no gradient) it is three plain tensor ops: the autograd function's
    per-call cost is kept for training.

    Examples:
        >>> x = torch.linspace(-20, 20, 1001)
        >>> bool(torch.allclose(fast_tanh(x), torch.tanh(x), atol=3e-7, rtol=0))
        True
    """
    if (_kernel or tanh_kernel()) == "torch":
        return torch.tanh(x)
    if x.requires_grad and torch.is_grad_enabled():
        return _SigmoidTanh.apply(x)
    return _sigmoid_tanh(x)


class FastTanh(nn.Module):
    """Drop-in for :class:`torch.nn.Tanh` (``activation_class`` of TorchRL's ``MLP``),
    computed by :func:`fast_tanh` (the faster of two kernels on this CPU).

    Examples:
        >>> from torchrl.modules import MLP
        >>> net = MLP(in_features=3, out_features=2, num_cells=[8], activation_class=FastTanh)
        >>> net(torch.zeros(4, 3)).shape
        torch.Size([4, 2])
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fast_tanh(x)
