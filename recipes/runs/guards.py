"""Guards against non-finite values: stop a run at the first NaN or inf, naming it."""

from __future__ import annotations

import math

import torch


class NonFiniteError(RuntimeError):
    """A NaN or inf in a quantity the run depends on."""


def require_finite(iteration: int, name: str, value: torch.Tensor) -> None:
    """Raises :class:`NonFiniteError` naming the iteration and the quantity."""
    if value.numel() == 1 and math.isfinite(value.item()):  # a loss, per epoch: no tensor ops
        return
    finite = torch.isfinite(value)
    if not bool(finite.all()):
        bad = int((~finite).sum())
        raise NonFiniteError(
            f"error: iteration {iteration}: {name} holds {bad} non-finite value(s) "
            f"(nan or inf) out of {value.numel()}; the last good checkpoint is kept"
        )
