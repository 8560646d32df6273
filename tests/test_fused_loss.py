"""FusedClipPPOLoss computes what ClipPPOLoss computes: the same terms, the same gradients."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss

from torchrl_ue import AnnealedNormalScale, FastTanh, FusedClipPPOLoss, activations
from torchrl_ue.activations import set_tanh_kernel

OBS, ACT = 5, 3


class ParameterFreeNorm(nn.Module):
    """Stands in for the recipe's observation normaliser: buffers, no parameters."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("loc", torch.linspace(-0.5, 0.5, OBS))
        self.register_buffer("inv_std", torch.linspace(0.5, 2.0, OBS))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.loc) * self.inv_std).clamp(-10, 10)


def models(activation=nn.Tanh, scale=None, distribution=IndependentNormal, seed=0):
    torch.manual_seed(seed)
    norm = ParameterFreeNorm()
    loc_net = MLP(
        in_features=OBS, out_features=ACT, num_cells=[16, 16], activation_class=activation
    )
    scale = scale if scale is not None else AnnealedNormalScale(1000, log_std_init=-0.5)
    actor = ProbabilisticActor(
        TensorDictModule(
            nn.Sequential(norm, loc_net, scale), in_keys=["observation"], out_keys=["loc", "scale"]
        ),
        in_keys=["loc", "scale"],
        distribution_class=distribution,
        return_log_prob=True,
    )
    value_net = MLP(
        in_features=OBS, out_features=1, num_cells=[16, 16], activation_class=activation
    )
    critic = ValueOperator(nn.Sequential(norm, value_net), in_keys=["observation"])
    return actor, critic


def batch_for(actor, shape=(64,), seed=1) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict({"observation": torch.randn(*shape, OBS, generator=g)}, list(shape))
    with torch.no_grad():
        td = actor(td)
    td["advantage"] = torch.randn(*shape, 1, generator=g)
    td["value_target"] = torch.randn(*shape, 1, generator=g)
    # move the policy away from the one that collected, so that some ratios leave the clip range
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    return td


def pair(actor, critic, **kwargs):
    """A ClipPPOLoss and a FusedClipPPOLoss over deep copies of the same models."""
    options = {
        "clip_epsilon": 0.2,
        "entropy_bonus": False,
        "critic_coeff": 0.5,
        "loss_critic_type": "l2",
        "normalize_advantage": True,
        **kwargs,
    }
    a2, c2 = copy.deepcopy((actor, critic))  # one copy of the shared normaliser
    return (
        ClipPPOLoss(actor, critic, functional=False, **options),
        FusedClipPPOLoss(a2, c2, **options),
    )


def total(terms) -> torch.Tensor:
    return sum(v for k, v in terms.items() if k.startswith("loss_"))


@pytest.mark.parametrize("activation", [nn.Tanh, FastTanh, nn.ReLU])
@pytest.mark.parametrize("critic_type", ["l2", "smooth_l1"])
def test_fused_terms_and_gradients_match_clip_ppo(activation, critic_type):
    actor, critic = models(activation)
    batch = batch_for(actor)
    reference, fused = pair(actor, critic, loss_critic_type=critic_type)
    expected, got = reference(batch.clone()), fused(batch.clone())
    assert set(got.keys()) == set(expected.keys())
    assert expected["clip_fraction"] > 0.1  # the clipped branch is exercised
    for key in expected.keys():
        assert got[key].shape == expected[key].shape, key
        torch.testing.assert_close(got[key], expected[key], rtol=1e-5, atol=1e-6, msg=key)
    total(expected).backward()
    total(got).backward()
    for (name, p), q in zip(reference.named_parameters(), fused.parameters()):
        assert p.grad is not None and p.grad.abs().sum() > 0, name
        torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6, msg=name)


def test_fused_handles_batch_dims_entropy_and_raw_advantage():
    actor, critic = models()
    batch = batch_for(actor, shape=(4, 16))
    options = {"normalize_advantage": False, "entropy_bonus": True, "entropy_coeff": 0.01}
    reference, fused = pair(actor, critic, **options)
    expected, got = reference(batch.clone()), fused(batch.clone())
    for key in expected.keys():
        torch.testing.assert_close(got[key], expected[key], rtol=1e-5, atol=1e-6, msg=key)
    # the objective's and the critic loss's upstream gradients are honoured separately
    (2.0 * expected["loss_objective"] + 3.0 * expected["loss_critic"]).backward()
    (2.0 * got["loss_objective"] + 3.0 * got["loss_critic"]).backward()
    for p, q in zip(reference.parameters(), fused.parameters()):
        torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6)


def test_fused_without_importance_stats_gives_the_same_losses_and_gradients():
    actor, critic = models()
    batch = batch_for(actor)
    full = FusedClipPPOLoss(actor, critic, critic_coeff=0.5, loss_critic_type="l2")
    lean = FusedClipPPOLoss(
        copy.deepcopy(actor), copy.deepcopy(critic), critic_coeff=0.5, loss_critic_type="l2",
        log_importance_stats=False,
    )  # fmt: skip
    expected, got = full(batch.clone()), lean(batch.clone())
    left_out = {"ESS", "max_ratio", "mean_ratio"}
    assert set(expected.keys()) - set(got.keys()) == left_out
    assert set(full.out_keys) - set(lean.out_keys) == left_out
    assert not left_out & set(lean.out_keys)
    for key in got.keys():
        assert torch.equal(got[key], expected[key]), key
    total(expected).backward()
    total(got).backward()
    for p, q in zip(full.parameters(), lean.parameters(), strict=True):
        assert torch.equal(q.grad, p.grad)


def test_fused_without_critic_coeff_leaves_the_value_loss_out_as_clip_ppo():
    actor, critic = models()
    batch = batch_for(actor)
    reference, fused = pair(actor, critic, critic_coeff=0.0)
    expected, got = reference(batch.clone()), fused(batch.clone())
    assert "loss_critic" not in expected.keys()
    assert set(got.keys()) == set(expected.keys())
    total(expected).backward()
    total(got).backward()
    for (name, p), q in zip(reference.named_parameters(), fused.parameters()):
        if name.startswith("critic"):
            assert p.grad is None and q.grad is None, name
        else:
            torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6, msg=name)


@pytest.mark.parametrize("critic_type", ["l2", "smooth_l1"])
def test_fused_loss_critic_alone_matches_clip_ppo(critic_type):
    actor, critic = models()
    batch = batch_for(actor, shape=(4, 16))
    reference, fused = pair(actor, critic, loss_critic_type=critic_type)
    (expected, _, expected_ev), (got, clip, got_ev) = (
        m.loss_critic(batch.clone()) for m in (reference, fused)
    )
    assert clip is None
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got_ev, expected_ev, rtol=1e-5, atol=1e-6)
    weight = torch.rand(expected.shape, generator=torch.Generator().manual_seed(2))
    (weight * expected).sum().backward()  # any upstream gradient, not only the mean's
    (weight * got).sum().backward()
    for (name, p), q in zip(reference.named_parameters(), fused.parameters()):
        if name.startswith("critic"):
            assert p.grad.abs().sum() > 0, name
            torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6, msg=name)
        else:
            assert p.grad is None and q.grad is None, name


def test_fused_training_follows_clip_ppo_over_many_updates():
    actor, critic = models()
    batch = batch_for(actor, shape=(128,))
    reference, fused = pair(actor, critic)
    start = [p.detach().clone() for p in fused.parameters()]
    optims = [torch.optim.Adam(m.parameters(), lr=1e-3) for m in (reference, fused)]
    for _ in range(30):
        for module, optim in zip((reference, fused), optims):
            optim.zero_grad()
            total(module(batch)).backward()
            optim.step()
    for p, q in zip(reference.parameters(), fused.parameters()):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)
    assert any(not torch.allclose(p, p0) for p, p0 in zip(fused.parameters(), start))


def test_fused_without_grad_gives_the_values_and_no_gradients():
    actor, critic = models()
    batch = batch_for(actor)
    reference, fused = pair(actor, critic)
    with torch.no_grad():
        got = fused(batch)
    torch.testing.assert_close(got["loss_objective"], reference(batch)["loss_objective"])
    assert not got["loss_objective"].requires_grad
    assert all(p.grad is None for p in fused.parameters())


def test_fused_state_dict_is_clip_ppo_state_dict():
    actor, critic = models()
    reference, fused = pair(actor, critic)
    assert list(fused.state_dict().keys()) == list(reference.state_dict().keys())
    fused.load_state_dict(reference.state_dict())


@pytest.mark.parametrize(
    "build, kwargs, message",
    [
        (lambda: models(activation=nn.ELU), {}, "activations"),
        (lambda: models(distribution=TanhNormal), {}, "IndependentNormal"),
        (lambda: models(scale=AddStateIndependentNormalScale(ACT)), {}, "AnnealedNormalScale"),
        (models, {"clip_value": 0.2}, "clip_value"),
        (models, {"loss_critic_type": "l1"}, "loss_critic_type"),
        (models, {"functional": True}, "functional"),
    ],
)
def test_fused_rejects_what_it_cannot_compute(build, kwargs, message):
    actor, critic = build()
    with pytest.raises(ValueError, match=message):
        FusedClipPPOLoss(actor, critic, critic_coeff=0.5, **{"loss_critic_type": "l2", **kwargs})


def test_fused_rejects_shared_parameters():
    actor, _ = models()
    trunk = actor.module[0].module[1]
    critic = ValueOperator(
        nn.Sequential(trunk, nn.Tanh(), nn.Linear(ACT, 1)), in_keys=["observation"]
    )
    with pytest.raises(ValueError, match="shared"):
        FusedClipPPOLoss(actor, critic, critic_coeff=0.5, loss_critic_type="l2")


def test_fused_sees_in_place_changes_between_calls():
    # the prepared batch is reused across epochs: in-place changes to the batch, the
    # normaliser's statistics or the annealed scale must invalidate it
    actor, critic = models()
    batch = batch_for(actor)
    reference, fused = pair(actor, critic)
    fused(batch)
    changes = [
        lambda m: m.actor_network.module[0].module[0].loc.add_(0.3),  # normaliser statistics
        lambda m: m.actor_network.module[0].module[2].step(500),  # annealed std
        lambda m: batch["advantage"].mul_(-2.0),  # the batch itself
    ]
    for change in changes:
        for module in (reference, fused):
            if change is not changes[-1]:
                change(module)
        if change is changes[-1]:
            change(None)
        expected, got = reference(batch), fused(batch)
        for key in ("loss_objective", "loss_critic", "kl_approx"):
            torch.testing.assert_close(got[key], expected[key], rtol=1e-5, atol=1e-6, msg=key)


@pytest.mark.parametrize("kernel", ["sigmoid", "torch"])
def test_fused_fast_tanh_under_either_kernel(kernel):
    before = activations._kernel
    set_tanh_kernel(kernel)
    try:
        actor, critic = models(FastTanh)
        batch = batch_for(actor)
        reference, fused = pair(actor, critic)
        expected, got = reference(batch), fused(batch)
        torch.testing.assert_close(got["loss_objective"], expected["loss_objective"])
        total(expected).backward()
        total(got).backward()
        for p, q in zip(reference.parameters(), fused.parameters()):
            torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6)
    finally:
        activations._kernel = before


def twins(shape=(64,), **kwargs):
    """A batch and two FusedClipPPOLoss over deep copies of the same models (one for forward
    + backward(), one for forward_backward)."""
    actor, critic = models()
    batch = batch_for(actor, shape=shape)  # moves the actor: copied after
    options = {"critic_coeff": 0.5, "loss_critic_type": "l2", "normalize_advantage": True}
    options.update(kwargs)
    a2, c2 = copy.deepcopy((actor, critic))
    return batch, FusedClipPPOLoss(actor, critic, **options), FusedClipPPOLoss(a2, c2, **options)


@pytest.mark.parametrize(
    "shape, kwargs",
    [
        ((64,), {}),
        ((4, 16), {"entropy_bonus": True, "entropy_coeff": 0.01, "normalize_advantage": False}),
        ((64,), {"critic_coeff": 0.0}),  # no value loss: the critic gets no gradient
        ((64,), {"loss_critic_type": "smooth_l1", "log_importance_stats": False}),
    ],
)
def test_forward_backward_is_forward_then_backward_bit_for_bit(shape, kwargs):
    batch, by_autograd, fused = twins(shape, **kwargs)
    for _ in range(2):  # the second call adds to the gradients of the first
        expected = by_autograd(batch.clone())
        total(expected).backward()
        got = fused.forward_backward(batch.clone())
        assert list(got.keys()) == list(expected.keys())
        for key in expected.keys():
            assert not got[key].requires_grad, key
            assert torch.equal(got[key], expected[key].detach()), key
        for (name, p), q in zip(by_autograd.named_parameters(), fused.parameters(), strict=True):
            if p.grad is None:
                assert q.grad is None and kwargs.get("critic_coeff") == 0.0, name
            else:
                assert torch.equal(q.grad, p.grad), name
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in fused.parameters())


def test_forward_backward_leaves_frozen_parameters_and_falls_back_without_advantage():
    batch, by_autograd, fused = twins()
    for module in (by_autograd, fused):
        module.critic_network.requires_grad_(False)
    total(by_autograd(batch.clone())).backward()
    fused.forward_backward(batch.clone())
    for p, q in zip(by_autograd.parameters(), fused.parameters(), strict=True):
        assert (p.grad is None) == (q.grad is None) and (
            p.grad is None or torch.equal(p.grad, q.grad)
        )
    assert all(q.grad is None for q in fused.critic_network.parameters())
    # forward too: the actor's objective keeps its gradient beside a frozen critic
    assert all(p.grad is not None for p in by_autograd.actor_network.parameters())
    # no advantage entry: ClipPPOLoss computes it (with its GAE); forward_backward through autograd
    batch, by_autograd, fused = twins()
    batch = batch.exclude("advantage")
    batch["next"] = batch.select("observation").clone()
    batch["next", "reward"] = torch.ones(64, 1)
    batch["next", "done"] = batch["next", "terminated"] = torch.zeros(64, 1, dtype=torch.bool)
    from torchrl.objectives.value import GAE

    for module in (by_autograd, fused):
        module.make_value_estimator(GAE(gamma=0.9, lmbda=0.9, value_network=module.critic_network))
    total(by_autograd(batch.clone())).backward()
    got = fused.forward_backward(batch.clone())
    assert not got["loss_objective"].requires_grad
    for p, q in zip(by_autograd.parameters(), fused.parameters(), strict=True):
        torch.testing.assert_close(q.grad, p.grad)


@pytest.mark.parametrize("critic_type", ["l2", "smooth_l1"])
def test_critic_forward_backward_is_mean_loss_critic_then_backward(critic_type):
    batch, by_autograd, fused = twins((4, 16), loss_critic_type=critic_type)
    expected = by_autograd.loss_critic(batch.clone())[0].mean()
    expected.backward()
    got = fused.critic_forward_backward(batch.clone())
    assert not got.requires_grad and torch.equal(got, expected.detach())
    for (name, p), q in zip(by_autograd.named_parameters(), fused.parameters(), strict=True):
        if name.startswith("critic"):
            assert p.grad.abs().sum() > 0 and torch.equal(q.grad, p.grad), name
        else:
            assert p.grad is None and q.grad is None, name
