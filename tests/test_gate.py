import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.conftest import make_actor, perturb_
from torchrl_ue import UncertaintyGate
from torchrl_ue.functional import action_distance_ratio
from torchrl_ue.gate import deterministic_action

RANDOM = ExplorationType.RANDOM


def obs_td(batch=(6,), obs_dim=3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {"observation": torch.randn(*batch, obs_dim, generator=gen)}, batch_size=batch
    )


def moved_gate(distribution="tanh_normal", **kwargs):
    """A gate whose actor moved away from its snapshot, as after one update."""
    gate = UncertaintyGate(make_actor(distribution, **kwargs))
    perturb_(gate.actor, 0.3)
    return gate


def test_snapshot_starts_equal_to_actor(distribution):
    gate = UncertaintyGate(make_actor(distribution))
    for p, q in zip(gate.actor.parameters(), gate.prev_actor.parameters()):
        assert torch.equal(p, q) and p is not q
    assert not any(q.requires_grad for q in gate.prev_actor.parameters())
    assert gate.tau.item() == 0.0
    with set_exploration_type(RANDOM):
        td = gate(obs_td())
    assert td["ue_ratio"].eq(0).all()


@pytest.mark.parametrize("moved", [False, True])
def test_uncertainty_one_is_plain_ppo(distribution, moved):
    gate = moved_gate(distribution) if moved else UncertaintyGate(make_actor(distribution))
    with set_exploration_type(RANDOM):
        torch.manual_seed(123)
        expected = gate.actor(obs_td())
        torch.manual_seed(123)
        got = gate(obs_td())
    for key in ("action", "action_log_prob", "loc", "scale"):
        assert torch.equal(got[key], expected[key]), key
    assert got["ue_explore"].all()
    assert (got["ue_ratio"] > 0).all() == moved


def test_ratio_compares_current_and_previous_deterministic_actions(distribution):
    gate = moved_gate(distribution)
    td = obs_td()
    with set_exploration_type(RANDOM):
        out = gate(td.clone())
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        cur = gate.actor(td.clone())["action"]
        prev = gate.prev_actor(td.clone())["action"]
    torch.testing.assert_close(out["ue_ratio"], action_distance_ratio(cur, prev))
    assert not torch.equal(cur, prev)


def test_tau_inf_takes_mean_with_consistent_log_prob(distribution):
    gate = moved_gate(distribution)
    gate.tau.fill_(math.inf)
    with set_exploration_type(RANDOM):
        td = gate(obs_td())
    dist = gate.actor.build_dist_from_params(td)
    mean = deterministic_action(dist)
    assert not td["ue_explore"].any()
    assert torch.equal(td["action"], mean)
    torch.testing.assert_close(td["action_log_prob"], dist.log_prob(mean))
    assert torch.isfinite(td["action_log_prob"]).all()


def test_partial_gate_mixes_samples_and_means(distribution):
    gate = moved_gate(distribution)
    td = obs_td(batch=(64,))
    with set_exploration_type(RANDOM):
        ratio = gate(td.clone())["ue_ratio"]
        gate.tau.fill_(ratio.median())
        torch.manual_seed(5)
        sampled = gate.actor(td.clone())
        torch.manual_seed(5)
        out = gate(td.clone())
    explore = out["ue_explore"]
    assert torch.equal(explore, ratio >= ratio.median())
    assert 0 < explore.sum() < 64
    dist = gate.actor.build_dist_from_params(out)
    mean = deterministic_action(dist)
    assert torch.equal(out["action"][explore], sampled["action"][explore])
    assert torch.equal(out["action"][~explore], mean[~explore])
    lp = out["action_log_prob"]
    assert torch.equal(lp[explore], sampled["action_log_prob"][explore])
    assert torch.equal(lp[~explore], dist.log_prob(mean)[~explore])
    # loc and scale are the actor's own, never overwritten
    assert torch.equal(out["loc"], sampled["loc"]) and torch.equal(out["scale"], sampled["scale"])


@pytest.mark.parametrize("mode", [ExplorationType.DETERMINISTIC, ExplorationType.MEAN])
def test_evaluation_modes_are_transparent(mode):
    gate = moved_gate("normal")
    gate.tau.fill_(0.5)
    with set_exploration_type(mode):
        expected = gate.actor(obs_td())
        got = gate(obs_td())
    assert set(got.keys()) == set(expected.keys())
    assert "ue_ratio" not in got.keys()
    for key in expected.keys():
        assert torch.equal(got[key], expected[key]), key


def test_no_exploration_type_samples_as_random():
    gate = moved_gate("tanh_normal")
    torch.manual_seed(0)
    out = gate(obs_td())
    with set_exploration_type(RANDOM):
        torch.manual_seed(0)
        expected = gate.actor(obs_td())
    assert torch.equal(out["action"], expected["action"])
    assert "ue_ratio" in out.keys()


@pytest.mark.parametrize("batch", [(), (4,), (3, 5)])
def test_any_batch_shape(distribution, batch):
    gate = moved_gate(distribution)
    ratio = None
    with set_exploration_type(RANDOM):
        ratio = gate(obs_td(batch))["ue_ratio"]
        gate.tau.fill_(ratio.median() if ratio.numel() > 1 else math.inf)
        out = gate(obs_td(batch))
    assert out["ue_ratio"].shape == torch.Size(batch)
    assert out["ue_ratio"].dtype == torch.float32
    assert out["ue_explore"].shape == torch.Size(batch)
    assert out["ue_explore"].dtype == torch.bool
    assert out["action"].shape == torch.Size(batch) + (2,)


def test_snapshot_copies_parameters_and_buffers():
    gate = UncertaintyGate(make_actor("tanh_normal", annealed_scale=True))
    perturb_(gate.actor, 0.5)
    scale = gate.actor.module[0].module[-1]
    scale.step(500)
    assert not torch.equal(gate.prev_actor.module[0].module[-1].frames, scale.frames)
    gate.snapshot_()
    for (name, p), (_, q) in zip(
        gate.actor.state_dict().items(), gate.prev_actor.state_dict().items()
    ):
        assert torch.equal(p, q), name
    assert not any(q.requires_grad for q in gate.prev_actor.parameters())
    with set_exploration_type(RANDOM):
        assert gate(obs_td())["ue_ratio"].eq(0).all()


def test_state_dict_round_trip_restores_tau_and_snapshot():
    gate = moved_gate("tanh_normal")
    gate.tau.fill_(0.25)
    restored = UncertaintyGate(make_actor("tanh_normal", seed=99))
    restored.load_state_dict(gate.state_dict())
    assert restored.tau.item() == 0.25
    for p, q in zip(gate.prev_actor.parameters(), restored.prev_actor.parameters()):
        assert torch.equal(p, q)
    with set_exploration_type(RANDOM):
        torch.manual_seed(0)
        a = gate(obs_td())
        torch.manual_seed(0)
        b = restored(obs_td())
    assert torch.equal(a["action"], b["action"]) and torch.equal(a["ue_ratio"], b["ue_ratio"])


def test_rejects_non_probabilistic_actor():
    with pytest.raises(TypeError, match="ProbabilisticActor"):
        UncertaintyGate(torch.nn.Linear(3, 2))


def test_gradients_flow_through_sampled_actions():
    gate = moved_gate("normal")
    with set_exploration_type(RANDOM):
        out = gate(obs_td())
    out["action_log_prob"].sum().backward()
    assert all(p.grad is not None for p in gate.actor.parameters())
    assert all(q.grad is None for q in gate.prev_actor.parameters())


@pytest.mark.parametrize("annealed", [False, True])
def test_raw_tensor_path_for_independent_normal_equals_the_generic_path(annealed):
    # an IndependentNormal actor: the gate reads loc and runs the snapshot on raw tensors
    fast = moved_gate("independent_normal", annealed_scale=annealed)
    generic = moved_gate("independent_normal", annealed_scale=annealed)
    generic.load_state_dict(fast.state_dict())
    generic._head = generic._prev_head = None  # what every other distribution takes
    generic._raw_sample = False
    assert fast._head is not None and moved_gate("tanh_normal")._head is None
    assert fast._raw_sample and not moved_gate("tanh_normal")._raw_sample
    td = obs_td(batch=(64,))
    with set_exploration_type(RANDOM):
        ratio = fast(td.clone())["ue_ratio"]
        for gate in (fast, generic):
            gate.tau.fill_(ratio.median())
        torch.manual_seed(3)
        a = fast(td.clone())
        torch.manual_seed(3)
        b = generic(td.clone())
    assert 0 < a["ue_explore"].sum() < 64
    for key in ("action", "action_log_prob", "ue_ratio", "ue_explore", "loc", "scale"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=1e-6, msg=key)
    # the raw sampling is the actor's own, draw for draw: bitwise where the state explores
    fast.tau.zero_()
    torch.manual_seed(4)
    a = fast(td.clone())
    torch.manual_seed(4)
    with set_exploration_type(RANDOM):
        b = fast.actor(td.clone())
    for key in ("action", "action_log_prob", "loc", "scale"):
        assert torch.equal(a[key], b[key]), key


def test_raw_path_runs_the_heads_leaf_by_leaf_and_respects_hooks():
    gate = moved_gate("independent_normal", annealed_scale=True)
    leaves, modules = gate._head_chain
    assert [type(m).__name__ for m in leaves][:3] == ["Linear", "Tanh", "Linear"]
    assert gate._prev_chain[0][0] is not leaves[0]  # the snapshot's own modules
    td = obs_td(batch=(8,))
    calls = []
    handle = leaves[0].register_forward_hook(lambda m, i, o: calls.append(1) or o * 0)
    try:
        with set_exploration_type(RANDOM):
            torch.manual_seed(5)
            a = gate(td.clone())
            torch.manual_seed(5)
            b = gate.actor(td.clone())
    finally:
        handle.remove()
    assert len(calls) == 2  # the hook ran, and changed the output, in both calls
    for key in ("action", "action_log_prob", "loc", "scale"):
        assert torch.equal(a[key], b[key]), key
    with set_exploration_type(RANDOM):
        torch.manual_seed(5)
        c = gate(td.clone())
    assert not torch.equal(a["loc"], c["loc"])  # no hook: the network's own output again
