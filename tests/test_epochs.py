"""The recipe's epoch helpers (recipes/epochs.py, recipes/lean_optim.py): the gradients, the
clipping and the Adam step as torch computes them, bit for bit."""

from __future__ import annotations

import copy
import sys

import pytest
import torch
from torch import nn
from torchrl.objectives import ClipPPOLoss

from tests.recipe_helpers import ROOT
from tests.test_fused_loss import batch_for, models, total
from torchrl_ue import FusedClipPPOLoss

sys.path.insert(0, str(ROOT / "recipes"))

from epochs import loss_and_gradients  # noqa: E402
from lean_optim import adam_step, clip_grad_norm_, zero_grad  # noqa: E402


def _net_with_grads(scale: float, seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(7, 32), nn.Tanh(), nn.Linear(32, 3))
    net(torch.randn(50, 7)).square().sum().mul(scale).backward()
    return net


@pytest.mark.parametrize("scale", [100.0, 1e-4])  # clipped, and left as it is (coefficient 1)
def test_clip_grad_norm_is_torchs_bit_for_bit(scale):
    ours, theirs = _net_with_grads(scale), _net_with_grads(scale)
    before = [p.grad.clone() for p in ours.parameters()]
    clip_grad_norm_(list(ours.parameters()), 0.5)
    torch.nn.utils.clip_grad_norm_(list(theirs.parameters()), 0.5)
    for p, q, g in zip(ours.parameters(), theirs.parameters(), before, strict=True):
        assert torch.equal(p.grad, q.grad)
        assert torch.equal(p.grad, g) == (scale < 1)  # changed exactly when clipped
    norm = torch.linalg.vector_norm(torch.cat([p.grad.flatten() for p in ours.parameters()]))
    assert norm <= 0.5 + 1e-6


def test_clip_grad_norm_leaves_parameters_without_gradient_to_torch():
    net = _net_with_grads(100.0)
    frozen = nn.Parameter(torch.ones(4))  # no .grad
    params = [*net.parameters(), frozen]
    reference = copy.deepcopy(params)
    for p, q in zip(params, reference):
        q.grad = None if p.grad is None else p.grad.clone()
    clip_grad_norm_(params, 0.5)
    torch.nn.utils.clip_grad_norm_(reference, 0.5)
    assert frozen.grad is None
    for p, q in zip(params[:-1], reference[:-1]):
        assert torch.equal(p.grad, q.grad)


@pytest.mark.parametrize("fused", [True, False])
def test_loss_and_gradients_is_forward_then_backward(fused):
    actor, critic = models()
    batch = batch_for(actor)
    options = {"critic_coeff": 0.5, "loss_critic_type": "l2", "normalize_advantage": True}
    kind = FusedClipPPOLoss if fused else ClipPPOLoss
    if not fused:
        options["functional"] = False
    expected_module = kind(actor, critic, **options)
    got_module = kind(*copy.deepcopy((actor, critic)), **options)
    expected = expected_module(batch.clone())
    total(expected).backward()
    got = loss_and_gradients(got_module, batch.clone())
    assert set(got.keys()) == set(expected.keys())
    for key in expected.keys():
        assert not got[key].requires_grad, key
        assert torch.equal(got[key], expected[key].detach()), key
    for p, q in zip(expected_module.parameters(), got_module.parameters(), strict=True):
        assert p.grad is not None and torch.equal(q.grad, p.grad)


@pytest.mark.parametrize(
    "options",
    [
        {"fused": True},
        {"fused": True, "weight_decay": 0.1, "amsgrad": True, "maximize": True},
        {"fused": True, "weight_decay": 0.1, "decoupled_weight_decay": True},
        {"foreach": True},  # not fused: Adam.step itself
    ],
)
def test_adam_step_is_optimizer_step_bit_for_bit(options):
    ours, theirs = _net_with_grads(1.0), _net_with_grads(1.0)
    optims = [
        torch.optim.Adam(m.parameters(), lr=1e-2, eps=1e-5, **options) for m in (ours, theirs)
    ]
    fallbacks = []  # adam_step's calls of step(): the first (no state yet), or all if not fused
    optims[0].step = lambda: (fallbacks.append(1), torch.optim.Adam.step(optims[0]))
    x = torch.randn(50, 7, generator=torch.Generator().manual_seed(3))
    for i in range(5):
        for module, optim, step in zip((ours, theirs), optims, (adam_step, torch.optim.Adam.step)):
            optim.zero_grad()
            module(x).square().sum().backward()
            if i == 3:  # the learning rate as a schedule changes it
                optim.param_groups[0]["lr"] = 3e-3
            step(optim)  # the first one initialises the state through Adam.step
    for p, q in zip(ours.parameters(), theirs.parameters(), strict=True):
        assert torch.equal(p, q)
    for (k, a), (_, b) in zip(
        optims[0].state_dict()["state"].items(), optims[1].state_dict()["state"].items()
    ):
        assert all(torch.equal(a[n], b[n]) for n in a), k
    assert float(optims[0].state_dict()["state"][0]["step"]) == 5
    assert len(fallbacks) == (1 if options.get("fused") else 5)


def test_adam_step_goes_through_step_for_hooks_and_missing_gradients():
    net = _net_with_grads(1.0)
    optim = torch.optim.Adam(net.parameters(), lr=1e-2, fused=True)
    optim.step()  # the state exists now
    calls = []
    handle = optim.register_step_post_hook(lambda *_: calls.append(1))
    adam_step(optim)
    assert calls == [1]
    handle.remove()
    first = next(net.parameters())
    first.grad = None  # Adam.step skips it; the functional call would need every gradient
    before = first.detach().clone()
    adam_step(optim)
    assert torch.equal(first, before)
    assert float(optim.state[first]["step"]) == 2  # stepped twice (the first two calls)


def test_zero_grad_leaves_what_optimizer_zero_grad_leaves():
    ours, theirs = _net_with_grads(1.0), _net_with_grads(1.0)
    extra = nn.Parameter(torch.ones(3))  # a second group, with a gradient
    extra.grad = torch.ones(3)
    optims = [torch.optim.Adam(m.parameters(), fused=True) for m in (ours, theirs)]
    optims[0].add_param_group({"params": [extra]})
    zero_grad(optims[0])
    optims[1].zero_grad()
    assert all(p.grad is None for p in [*ours.parameters(), extra, *theirs.parameters()])
