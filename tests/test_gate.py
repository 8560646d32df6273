import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import distributions as D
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


def _check_gated(gate, td, out):
    """What the gate's output must satisfy whatever the RNG: exploiters take the deterministic
    action with its density, explorers keep a sample with the density of that sample."""
    dist = gate.actor.get_dist(td.clone())
    mean = deterministic_action(dist)
    expected_ratio = action_distance_ratio(mean, gate.previous_action(td), gate.eps)
    torch.testing.assert_close(out["ue_ratio"], expected_ratio, rtol=1e-6, atol=1e-6)
    explore = out["ue_explore"]
    assert torch.equal(explore, out["ue_ratio"] >= gate.tau)
    torch.testing.assert_close(out["action"][~explore], mean[~explore], rtol=0, atol=1e-6)
    torch.testing.assert_close(
        out["action_log_prob"], dist.log_prob(out["action"]), rtol=1e-4, atol=1e-4
    )


@pytest.mark.parametrize("distribution", ["independent_normal", "tanh_normal"])
def test_gate_works_under_torch_compile(distribution):
    # one graph: fullgraph=True raises at any graph break (the unscheduled-gate check is
    # skipped while compiling: a break there costs a tenth of a collector's step time).
    # Dynamo and AOTAutograd trace it as for inductor; inductor's C++ code for the gate runs
    # in tests/test_compose.py's compile_policy collector, exactly
    gate = moved_gate(distribution, annealed_scale=distribution == "independent_normal")
    td = obs_td(batch=(64,))
    with set_exploration_type(RANDOM):
        gate.tau.fill_(gate(td.clone())["ue_ratio"].median())
        compiled = torch.compile(gate, fullgraph=True, backend="aot_eager")
        out = compiled(td.clone())
    assert 0 < out["ue_explore"].sum() < 64
    _check_gated(gate, td, out)
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # transparent there too
        torch.testing.assert_close(
            compiled(td.clone())["action"], gate.actor(td.clone())["action"], rtol=0, atol=1e-6
        )


def _devices():
    cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
    return ["cpu", pytest.param("cuda", marks=cuda)]


@pytest.mark.parametrize("device", _devices())
def test_tau_and_snapshot_live_on_the_actors_device(device):
    gate = moved_gate("tanh_normal").to(device)
    assert gate.tau.device.type == device
    assert all(p.device.type == device for p in gate.prev_actor.parameters())
    td = obs_td(batch=(32,)).to(device)
    with set_exploration_type(RANDOM):
        gate.tau.fill_(gate(td.clone())["ue_ratio"].median())
        out = gate(td.clone())
    assert out["action"].device.type == device and 0 < out["ue_explore"].sum() < 32
    _check_gated(gate, td, out)
    gate.snapshot_()
    with set_exploration_type(RANDOM):
        assert gate(td.clone())["ue_ratio"].eq(0).all()


def discrete_actor(distribution_class, spec=None):
    from torchrl.modules import ProbabilisticActor

    net = TensorDictModule(torch.nn.Linear(3, 4), in_keys=["observation"], out_keys=["logits"])
    return ProbabilisticActor(
        net, in_keys=["logits"], distribution_class=distribution_class, spec=spec,
        return_log_prob=True,
    )  # fmt: skip


@pytest.mark.parametrize("name", ["OneHotCategorical", "MaskedCategorical"])
def test_a_discrete_actor_is_refused_when_the_gate_is_built(name):
    from torchrl import modules

    with pytest.raises(TypeError, match=f"{name} is discrete.*continuous actions") as err:
        UncertaintyGate(discrete_actor(getattr(modules, name)))
    assert "\n" not in str(err.value)


def test_a_discrete_action_spec_is_refused_whatever_the_distribution():
    from torchrl.data import OneHot
    from torchrl.modules import TanhNormal

    with pytest.raises(TypeError, match="action spec is OneHot.*discrete"):
        UncertaintyGate(discrete_actor(TanhNormal, spec=OneHot(4)))


def test_integer_actions_are_refused_at_the_first_forward():
    class Counts(D.Distribution):  # a discrete distribution the gate does not know by name
        arg_constraints = {}

        def __init__(self, logits):
            self.logits = logits
            super().__init__(logits.shape[:-1], validate_args=False)

        @property
        def mean(self):
            return self.logits.argmax(-1)

        def sample(self, sample_shape=()):
            return self.logits.argmax(-1)

        def log_prob(self, value):
            return torch.zeros(value.shape)

    gate = UncertaintyGate(discrete_actor(Counts))
    td = TensorDict({"observation": torch.randn(5, 3)}, [5])
    with pytest.raises(TypeError, match="torch.int64.*continuous actions"):
        with set_exploration_type(ExplorationType.RANDOM):
            gate(td)
