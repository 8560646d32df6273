"""The gate and scheduler inside real TorchRL collectors and on-policy losses."""

from fractions import Fraction

import pytest
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import A2CLoss, ClipPPOLoss, KLPENPPOLoss, ReinforceLoss
from torchrl.objectives.value import GAE

from tests.conftest import make_actor, make_pendulum_env, perturb_
from torchrl_ue import ThresholdScheduler, UncertaintyGate


def expected_tau(ratios: torch.Tensor, uncertainty: str) -> float:
    """docs/algorithm.md rule 4, computed independently with exact fractions and a full sort."""
    r = sorted(ratios.reshape(-1).tolist())
    n = int((1 - Fraction(uncertainty)) * len(r))
    if n == 0:
        return 0.0
    return float("inf") if n >= len(r) else r[n]


def pendulum_gate(seed=0):
    return UncertaintyGate(
        make_actor("tanh_normal", obs_dim=3, act_dim=1, annealed_scale=True, seed=seed)
    )


def test_collector_threshold_follows_formula_after_every_batch():
    torch.manual_seed(0)
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=0.8)
    collector = Collector(
        make_pendulum_env,
        gate,
        frames_per_batch=80,
        total_frames=400,
        postproc=sched,
        auto_register_policy_transforms=False,
    )
    collector.set_seed(0)
    tau_k, fractions = 0.0, []
    try:
        for k, data in enumerate(collector):
            assert data.numel() == 80
            ratios, explore = data["ue_ratio"], data["ue_explore"]
            # the batch was gated by tau_k, which the scheduler then reported
            assert torch.equal(explore, ratios >= tau_k)
            assert sched.stats["k"] == k and sched.stats["tau"] == pytest.approx(tau_k)
            assert sched.stats["posterior_uncertainty"] == pytest.approx(
                explore.float().mean().item()
            )
            assert gate.tau.item() == pytest.approx(expected_tau(ratios, "0.8"))
            if k > 0:
                assert (ratios > 0).any()  # the policy moved between batches
            fractions.append(sched.stats["explore_fraction"])
            tau_k = gate.tau.item()
            perturb_(gate.actor, 0.05, seed=k)  # stands in for the optimiser
    finally:
        collector.shutdown()
    assert int(sched.k) == 5
    # tau_1 ranks batch 0's ratios, all 0, so batch 1 explores everywhere; later ones gate
    assert fractions[:2] == [1.0, 1.0]
    assert any(0.0 < f < 1.0 for f in fractions[2:])


def two_worker_collector(gate, sched, total_frames):
    collector = MultiSyncCollector(
        [make_pendulum_env, make_pendulum_env],
        gate,
        frames_per_batch=80,
        total_frames=total_frames,
        postproc=sched,
        auto_register_policy_transforms=False,
    )
    collector.set_seed(0)
    return collector


def test_multisync_collector_carries_tau_and_snapshot_to_workers():
    torch.manual_seed(0)
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=0.5)
    collector = two_worker_collector(gate, sched, total_frames=320)
    tau_k, fractions = 0.0, []
    try:
        for k, data in enumerate(collector):
            ratios, explore = data["ue_ratio"], data["ue_explore"]
            # workers gated with the trainer's tau_k: only possible if it reached them
            assert torch.equal(explore, ratios >= tau_k)
            if k == 0:
                assert ratios.eq(0).all()  # snapshot == actor in the workers too
            else:
                assert (ratios > 0).any()  # workers hold theta_k and theta_{k-1}
            fractions.append(explore.float().mean().item())
            tau_k = gate.tau.item()
            perturb_(gate.actor, 0.05, seed=k)
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert any(0.0 < f < 1.0 for f in fractions[2:])  # only if tau reached the workers


def make_loss(name, actor, critic):
    if name == "clip_ppo":
        return ClipPPOLoss(actor_network=actor, critic_network=critic)
    if name == "klpen_ppo":
        return KLPENPPOLoss(actor_network=actor, critic_network=critic)
    if name == "a2c":
        return A2CLoss(actor_network=actor, critic_network=critic)
    return ReinforceLoss(actor_network=actor, critic_network=critic)


@pytest.mark.parametrize("loss_name", ["clip_ppo", "klpen_ppo", "a2c", "reinforce"])
def test_on_policy_losses_train_on_gated_batches(loss_name):
    torch.manual_seed(0)
    gate = pendulum_gate()
    actor = gate.actor  # the loss gets the bare actor, never the gate
    critic = ValueOperator(
        MLP(in_features=3, out_features=1, num_cells=[16]), in_keys=["observation"]
    )
    loss = make_loss(loss_name, actor, critic)
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
    sched = ThresholdScheduler(gate, uncertainty=0.9)
    collector = Collector(
        make_pendulum_env,
        gate,
        frames_per_batch=80,
        total_frames=240,
        postproc=sched,
        auto_register_policy_transforms=False,
    )
    start = [p.detach().clone() for p in actor.parameters()]
    try:
        for data in collector:
            with torch.no_grad():
                gae(data)
            for _ in range(3):
                terms = loss(data)
                total = sum(v for k, v in terms.items() if k.startswith("loss_"))
                assert torch.isfinite(total), terms
                optim.zero_grad()
                total.backward()
                optim.step()
    finally:
        collector.shutdown()
    # the gate gated for real: the third batch had states below tau
    assert sched.stats["tau"] > 0 and sched.stats["explore_fraction"] < 1.0
    assert sched.stats["posterior_uncertainty"] == pytest.approx(sched.stats["explore_fraction"])
    assert any(not torch.equal(p, q) for p, q in zip(actor.parameters(), start))
