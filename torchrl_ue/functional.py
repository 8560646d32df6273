"""The paper's formulas as pure tensor functions.

These sit beneath :class:`~torchrl_ue.UncertaintyGate` and
:class:`~torchrl_ue.ThresholdScheduler` the way
``torchrl.objectives.value.functional`` sits beneath the value estimators: no
module state, no TensorDict, each testable against a hand-computed case.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from decimal import Decimal

import torch

__all__ = [
    "action_distance_ratio",
    "exploration_threshold",
    "num_exploited",
    "pooled_exploration_threshold",
    "posterior_uncertainty",
]


def action_distance_ratio(
    action: torch.Tensor, prev_action: torch.Tensor, eps: float = 1e-8
) -> torch.Tensor:
    r"""Action distance ratio of the paper (Sec. 3.2.1).

    .. math::

        r(s) = \frac{\lVert a - a_{\text{prev}} \rVert_2}{\max(\lVert a_{\text{prev}} \rVert_2, \epsilon)}

    where the norms run over the last (action) dimension.

    Args:
        action (torch.Tensor): deterministic action of the current policy, shape ``[*B, d]``.
        prev_action (torch.Tensor): deterministic action of the previous policy on the
            same states, same shape as ``action``.
        eps (float, optional): lower bound on the denominator, so a zero previous
            action gives a large finite ratio rather than ``inf``/``nan``.
            Defaults to ``1e-8``.

    Returns:
        a tensor of shape ``[*B]`` (the batch shape).

    Examples:
        >>> import torch
        >>> from torchrl_ue.functional import action_distance_ratio
        >>> a = torch.tensor([[3.0, 4.0], [1.0, 0.0]])
        >>> prev = torch.tensor([[0.0, 4.0], [1.0, 0.0]])
        >>> action_distance_ratio(a, prev)
        tensor([0.7500, 0.0000])
    """
    if action.shape != prev_action.shape:
        raise ValueError(
            f"action and prev_action must have the same shape, got "
            f"{tuple(action.shape)} and {tuple(prev_action.shape)}."
        )
    if action.ndim == 0:
        raise ValueError("action must have at least one (action) dimension.")
    distance = torch.linalg.vector_norm(action - prev_action, dim=-1)
    norm = torch.linalg.vector_norm(prev_action, dim=-1)
    return distance / norm.clamp_min(eps)


def check_uncertainty(uncertainty: float) -> float:
    """``uncertainty`` as a float, or a ValueError unless it is a number in ``[0, 1]``."""
    try:
        u = float(uncertainty)
    except (TypeError, ValueError):
        raise ValueError(f"uncertainty must be a number in [0, 1], got {uncertainty!r}.") from None
    if math.isnan(u) or not 0.0 <= u <= 1.0:
        raise ValueError(f"uncertainty must be in [0, 1], got {u!r}.")
    return u


def num_exploited(uncertainty: float, length: int) -> int:
    r"""The rank :math:`n = \lfloor (1 - U) L \rfloor` of the exploration threshold.

    The product is computed in decimal arithmetic on the shortest decimal form of
    ``uncertainty``, so ``U = 0.8, L = 100`` gives ``20`` and not the ``19`` that
    binary floating point (``(1 - 0.8) * 100 == 19.999999999999996``) would give.

    Args:
        uncertainty (float): the ratio uncertainty level :math:`U \in [0, 1]`.
        length (int): the ranking length :math:`L` (number of states in the batch).

    Returns:
        the integer :math:`n`.

    Examples:
        >>> from torchrl_ue.functional import num_exploited
        >>> num_exploited(0.8, 100)
        20
        >>> num_exploited(1.0, 2048)
        0
    """
    u = check_uncertainty(uncertainty)
    if length < 0:
        raise ValueError(f"length must be non-negative, got {length}.")
    return math.floor((1 - Decimal(repr(u))) * length)


def exploration_threshold(ratios: torch.Tensor, uncertainty: float) -> torch.Tensor:
    r"""Exploration threshold :math:`\tau` from a batch of ratios (Sec. 3.2.2).

    With the ratios ranked in ascending order and :math:`n = \lfloor (1-U) L \rfloor`,
    :math:`\tau = 0` if :math:`n = 0` (explore everywhere, plain PPO),
    :math:`\tau = +\infty` if :math:`n \geq L` (exploit everywhere), and otherwise
    :math:`\tau` is the :math:`n`-th smallest ratio (0-based), so that on the
    batch it came from exactly :math:`n` states lie strictly below it when no
    ratios tie.

    Args:
        ratios (torch.Tensor): action distance ratios of one batch, any shape; all
            entries count (:math:`L` = ``ratios.numel()``).
        uncertainty (float): the ratio uncertainty level :math:`U \in [0, 1]`.

    Returns:
        a 0-dim float tensor on the device of ``ratios``.

    Raises:
        ValueError: if ``uncertainty`` is outside ``[0, 1]`` or NaN, or if
            ``ratios`` is empty or holds a non-finite value.

    Examples:
        >>> import torch
        >>> from torchrl_ue.functional import exploration_threshold
        >>> r = torch.tensor([0.4, 0.1, 0.3, 0.2, 0.5])
        >>> exploration_threshold(r, 0.6)  # n = floor(0.4 * 5) = 2
        tensor(0.3000)
        >>> exploration_threshold(r, 1.0)
        tensor(0.)
        >>> exploration_threshold(r, 0.0)
        tensor(inf)
    """
    u = check_uncertainty(uncertainty)
    if ratios.numel() == 0:
        raise ValueError("ratios is empty: cannot rank an empty batch.")
    flat = ratios.detach().reshape(-1)
    if not flat.dtype.is_floating_point:
        flat = flat.to(torch.get_default_dtype())
    if not bool(torch.isfinite(flat).all()):
        bad = int((~torch.isfinite(flat)).sum())
        raise ValueError(f"ratios holds {bad} non-finite value(s) (nan or inf).")
    length = flat.numel()
    n = num_exploited(u, length)
    if n == 0:
        return flat.new_zeros(())
    if n >= length:
        return flat.new_full((), math.inf)
    # kthvalue is 1-based: the (n+1)-th smallest is the n-th smallest, 0-based.
    return torch.kthvalue(flat, n + 1).values


def pooled_exploration_threshold(
    batches: Sequence[torch.Tensor], uncertainty: float
) -> torch.Tensor:
    r"""Exploration threshold ranked over the ratios of several batches together
    (``docs/algorithm.md``, rule 15): :func:`exploration_threshold` of their union, so
    :math:`n = \lfloor (1-U) \sum_j L_j \rfloor`. With one batch it is
    :func:`exploration_threshold` of that batch, exactly.

    Args:
        batches (sequence of torch.Tensor): the ratios of each batch (oldest first), each
            against the snapshot it was collected with.
        uncertainty (float): the ratio uncertainty level :math:`U \in [0, 1]`.

    Examples:
        >>> import torch
        >>> from torchrl_ue.functional import pooled_exploration_threshold
        >>> old, new = torch.tensor([0.1, 0.2, 0.3]), torch.tensor([0.6, 0.7, 0.8])
        >>> pooled_exploration_threshold([old, new], 0.5)  # n = floor(0.5 * 6) = 3
        tensor(0.6000)
    """
    if len(batches) == 1:
        return exploration_threshold(batches[0], uncertainty)
    return exploration_threshold(torch.cat([b.detach().reshape(-1) for b in batches]), uncertainty)


def posterior_uncertainty(ratios: torch.Tensor, tau: float | torch.Tensor) -> torch.Tensor:
    r"""Posterior ratio uncertainty level of a batch (Sec. 4.2).

    .. math::

        PU = 1 - \frac{\#\{r < \tau\}}{L}

    the fraction of the batch that explored under threshold :math:`\tau`.

    Args:
        ratios (torch.Tensor): the batch's action distance ratios, any shape.
        tau (float or torch.Tensor): the threshold the batch was collected with.

    Returns:
        a 0-dim float tensor in ``[0, 1]``.

    Examples:
        >>> import torch
        >>> from torchrl_ue.functional import posterior_uncertainty
        >>> r = torch.tensor([0.4, 0.1, 0.3, 0.2, 0.5])
        >>> posterior_uncertainty(r, 0.3)
        tensor(0.6000)
    """
    if ratios.numel() == 0:
        raise ValueError("ratios is empty: posterior uncertainty is undefined.")
    flat = ratios.detach().reshape(-1)
    dtype = flat.dtype if flat.dtype.is_floating_point else torch.get_default_dtype()
    tau = torch.as_tensor(tau, dtype=dtype, device=flat.device)
    below = (flat < tau).sum().to(dtype)
    return 1 - below / flat.numel()
