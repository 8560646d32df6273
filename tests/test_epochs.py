"""The epoch helpers of the recipe (recipes/epochs.py): gradients and clipping as torch has them."""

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

from epochs import clip_grad_norm_, loss_and_gradients  # noqa: E402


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
