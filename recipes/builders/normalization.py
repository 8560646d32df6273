"""Observation normalisation inside the models, with statistics updated once per batch."""

from __future__ import annotations

import torch
from torch import nn


class RunningObsNorm(nn.Module):
    """Normalises observations with running mean and variance held as buffers.

    It sits at the input of both actor and critic (one shared instance), so its
    statistics travel wherever the policy's weights do: into the gate's
    previous-policy snapshot, to multi-process collector workers with
    ``update_policy_weights_()``, into checkpoints, and frozen into evaluation
    (nothing updates them there). The trainer calls :meth:`update_` once per
    batch, *after* the epochs of updates, so that the loss sees the batch with
    the statistics it was collected under.

    Args:
        shape: observation shape (the last dimensions).

    Keyword Args:
        eps: added to the variance. Defaults to ``1e-8``.
        clip: normalised values are clipped to ``[-clip, clip]``. Defaults to ``10``.
    """

    def __init__(self, shape: int | tuple[int, ...], *, eps: float = 1e-8, clip: float = 10.0):
        super().__init__()
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.eps, self.clip = float(eps), float(clip)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("_loc", torch.zeros(shape))
        self.register_buffer("_inv_std", torch.ones(shape))

    @torch.no_grad()
    def update_(self, obs: torch.Tensor) -> None:
        """Merges a batch of observations into the statistics (Chan et al.'s parallel update)."""
        x = obs.detach().reshape(-1, *self.mean.shape).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean.add_(delta * n / total)
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._loc.copy_(self.mean)
        self._inv_std.copy_((self.var + self.eps).rsqrt())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return ((obs - self._loc) * self._inv_std).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"shape={tuple(self.mean.shape)}, count={int(self.count)}, clip={self.clip}"
