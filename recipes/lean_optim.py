"""``clip_grad_norm_``, ``Adam.step`` and ``zero_grad`` as the recipe's epochs call them: torch's
own ops, so the same numbers bit for bit (`tests/test_epochs.py`), without the per-call
bookkeeping that costs more than the arithmetic on a small MLP's parameters (measured inside
the epoch, where the GEMMs have evicted the caches: `docs/performance.md`, session 9). Anything
they do not cover goes to torch's own."""

from __future__ import annotations

import torch
from torch.optim import optimizer as _optimizer
from torch.optim.adam import adam


def clip_grad_norm_(params: list[torch.Tensor], max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_(params, max_norm)`` (the 2-norm, foreach) in its own
    ops, so the same gradients bit for bit, without its grouping of the tensors by device and
    dtype (~25 of its ~50 us per call on one CPU thread; it runs once per epoch and network).
    Parameters without a gradient, or of several devices or dtypes, go to torch's."""
    grads = [p.grad for p in params]
    if not grads or any(g is None for g in grads) or len({(g.device, g.dtype) for g in grads}) > 1:
        torch.nn.utils.clip_grad_norm_(params, max_norm)
        return
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
    torch._foreach_mul_(grads, torch.clamp(max_norm / (total + 1e-6), max=1.0))


def adam_step(optim: torch.optim.Optimizer) -> None:
    """``optim.step()``; for a fused ``torch.optim.Adam`` of one parameter group whose
    parameters all have a gradient and a state, one call of ``torch.optim.adam.adam`` (the
    functional API ``Adam.step`` calls) on the optimizer's own state and hyperparameters: the
    same update bit for bit, without ``step()``'s per-call bookkeeping (~70 of its ~150 us per
    epoch inside the recipe's loop, `docs/performance.md`). Anything else (a first step, step
    hooks, a parameter without gradient, another optimizer) goes through ``optim.step()``."""
    if (
        type(optim) is not torch.optim.Adam
        or len(optim.param_groups) != 1
        or optim._optimizer_step_pre_hooks
        or optim._optimizer_step_post_hooks
        or _optimizer._global_optimizer_pre_hooks
        or _optimizer._global_optimizer_post_hooks
    ):
        optim.step()
        return
    group = optim.param_groups[0]
    params, state = group["params"], optim.state
    if (
        not group["fused"]
        or group["capturable"]
        or group["differentiable"]
        or any(p.grad is None or p not in state or p.is_complex() for p in params)
    ):
        optim.step()
        return
    states = [state[p] for p in params]
    beta1, beta2 = group["betas"]
    with torch.no_grad():
        adam(
            params,
            [p.grad for p in params],
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [s["max_exp_avg_sq"] for s in states] if group["amsgrad"] else [],
            [s["step"] for s in states],
            amsgrad=group["amsgrad"],
            has_complex=False,
            beta1=beta1,
            beta2=beta2,
            lr=group["lr"],
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=group["maximize"],
            foreach=group["foreach"],
            capturable=False,
            differentiable=False,
            fused=True,
            grad_scale=getattr(optim, "grad_scale", None),
            found_inf=getattr(optim, "found_inf", None),
            decoupled_weight_decay=group["decoupled_weight_decay"],
        )


def zero_grad(optim: torch.optim.Optimizer) -> None:
    """``optim.zero_grad()`` (``set_to_none=True``, its default) without its profiler scope
    and per-call bookkeeping (~50 of its ~55 us per epoch inside the recipe's loop)."""
    for group in optim.param_groups:
        for p in group["params"]:
            p.grad = None
