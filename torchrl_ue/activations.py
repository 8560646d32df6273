"""A faster ``tanh`` for CPU training.

PyTorch's CPU ``torch.tanh`` kernel is several times slower than its ``torch.sigmoid``
kernel: on this project's machine (AMD EPYC, AVX-512, torch 2.13) one ``tanh`` of a
2,048 x 64 float32 tensor costs ~0.65 ms on one thread against ~0.1 ms for ``sigmoid``,
so the tanh activations of two 64 x 64 MLPs were ~40 % of a full-batch PPO epoch
(``benchmarks/update.py``). :func:`fast_tanh` computes the same function as
``2 * sigmoid(2 x) - 1`` (within 2e-7 of ``torch.tanh`` in float32, exact in real
arithmetic) and back-propagates with the derivative ``1 - tanh^2`` of its own output,
as ``torch.tanh`` does.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["FastTanh", "fast_tanh"]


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
    """``tanh(x)`` through the sigmoid kernel; differentiable.

    Without autograd (``torch.no_grad()``, inference mode, or an input that needs no
    gradient) it is three plain tensor ops: the autograd function's per-call cost is kept
    for training.

    Examples:
        >>> x = torch.linspace(-20, 20, 1001)
        >>> bool(torch.allclose(fast_tanh(x), torch.tanh(x), atol=3e-7, rtol=0))
        True
    """
    if x.requires_grad and torch.is_grad_enabled():
        return _SigmoidTanh.apply(x)
    return _sigmoid_tanh(x)


class FastTanh(nn.Module):
    """Drop-in for :class:`torch.nn.Tanh` (``activation_class`` of TorchRL's ``MLP``),
    computed by :func:`fast_tanh`.

    Examples:
        >>> from torchrl.modules import MLP
        >>> net = MLP(in_features=3, out_features=2, num_cells=[8], activation_class=FastTanh)
        >>> net(torch.zeros(4, 3)).shape
        torch.Size([4, 2])
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fast_tanh(x)
