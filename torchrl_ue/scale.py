"""The paper's non-learned exploration scale: a linearly annealed log std."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["AnnealedNormalScale"]


class AnnealedNormalScale(nn.Module):
    r"""Appends a state-independent, linearly annealed scale to a location tensor.

    The paper (Table 1) anneals the log standard deviation of the Gaussian
    exploration linearly from ``-0.1`` to ``-1.6`` over training (std
    ``0.905 -> 0.202``) and does not learn it. This module plays the part of
    :class:`~torchrl.modules.AddStateIndependentNormalScale` with that schedule:
    ``forward(loc)`` returns ``(loc, scale)`` with
    ``scale = exp(log_std).expand_as(loc)``.

    Args:
        annealing_frames (int): number of frames over which the log std moves
            from ``log_std_init`` to ``log_std_end``; it stays at ``log_std_end``
            afterwards.

    Keyword Args:
        log_std_init (float, optional): log std at frame 0. Defaults to ``-0.1``.
        log_std_end (float, optional): log std from ``annealing_frames`` on.
            Defaults to ``-1.6``.

    The position (``frames``) and the current ``log_std`` are registered
    buffers, so they travel in ``state_dict`` (checkpoints) and in the weights a
    multi-process collector sends to its workers.

    .. note::
        Call :meth:`step` with the number of frames collected in the training
        loop, as with :class:`~torchrl.modules.AdditiveGaussianModule`; nothing
        warns when it is forgotten.

    Examples:
        >>> import torch
        >>> from torchrl_ue import AnnealedNormalScale
        >>> scale = AnnealedNormalScale(1000)
        >>> loc, s = scale(torch.zeros(2, 3))
        >>> s.shape, round(s[0, 0].item(), 4)
        (torch.Size([2, 3]), 0.9048)
        >>> scale.step(500)
        >>> round(scale.log_std.item(), 4)
        -0.85
        >>> scale.step(10_000)
        >>> round(scale.log_std.item(), 4)
        -1.6
    """

    def __init__(
        self,
        annealing_frames: int,
        *,
        log_std_init: float = -0.1,
        log_std_end: float = -1.6,
    ) -> None:
        super().__init__()
        if int(annealing_frames) <= 0:
            raise ValueError(
                f"annealing_frames must be a positive integer, got {annealing_frames!r}."
            )
        self.annealing_frames = int(annealing_frames)
        self.register_buffer("log_std_init", torch.tensor(float(log_std_init)))
        self.register_buffer("log_std_end", torch.tensor(float(log_std_end)))
        self.register_buffer("frames", torch.zeros((), dtype=torch.long))
        self.register_buffer("log_std", torch.tensor(float(log_std_init)))

    def step(self, frames: int = 1) -> None:
        """Advances the schedule by ``frames`` frames.

        Args:
            frames (int, optional): frames collected since the last call. Defaults to ``1``.
        """
        if frames < 0:
            raise ValueError(f"frames must be non-negative, got {frames}.")
        self.frames.add_(int(frames))
        progress = min(int(self.frames) / self.annealing_frames, 1.0)
        self.log_std.copy_(self.log_std_init + progress * (self.log_std_end - self.log_std_init))

    def forward(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale = self.log_std.exp().to(loc.dtype).expand_as(loc)
        return loc, scale

    def extra_repr(self) -> str:
        return (
            f"annealing_frames={self.annealing_frames}, "
            f"log_std_init={self.log_std_init.item():.3g}, "
            f"log_std_end={self.log_std_end.item():.3g}"
        )
