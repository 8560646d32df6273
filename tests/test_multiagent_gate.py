"""The gate and the scheduler on a multi-agent actor (TorchRL's MultiAgentMLP on nested
``("agents", ...)`` keys, as in TorchRL's MAPPO/IPPO recipe): one ratio and one explore
decision per (env, agent) state, the threshold ranked over the batch's agent states."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torchrl.data import Bounded, Composite
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

from tests.conftest import perturb_
from torchrl_ue import ThresholdScheduler, UncertaintyGate
from torchrl_ue.functional import action_distance_ratio, exploration_threshold
from torchrl_ue.gate import deterministic_action

AGENTS, OBS, ACT, ENVS = 3, 4, 2, 8


def agents_actor(share_params: bool, seed: int = 0) -> ProbabilisticActor:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=OBS, n_agent_outputs=2 * ACT, n_agents=AGENTS, centralised=False,
            share_params=share_params, depth=1, num_cells=16,
        ),
        NormalParamExtractor(),
    )  # fmt: skip
    module = TensorDictModule(
        net, in_keys=[("agents", "observation")], out_keys=[("agents", "loc"), ("agents", "scale")]
    )
    spec = Composite(agents=Composite(action=Bounded(-1, 1, (AGENTS, ACT)), shape=(AGENTS,)))
    return ProbabilisticActor(
        module,
        spec=spec,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[("agents", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -torch.ones(ACT), "high": torch.ones(ACT)},
        return_log_prob=True,
    )


def observations(seed: int = 1) -> TensorDict:
    obs = torch.randn(ENVS, AGENTS, OBS, generator=torch.Generator().manual_seed(seed))
    return TensorDict(
        {"agents": TensorDict({"observation": obs}, batch_size=[ENVS, AGENTS])}, batch_size=[ENVS]
    )


@pytest.fixture(params=[True, False], ids=["shared", "per-agent"])
def share_params(request) -> bool:
    return request.param


def test_the_gate_writes_one_ratio_and_decision_per_agent_state(share_params):
    gate = UncertaintyGate(agents_actor(share_params))
    assert gate.ratio_key == ("agents", "ue_ratio") and gate.action_key == ("agents", "action")
    previous = {k: v.clone() for k, v in gate.actor.state_dict().items()}
    perturb_(gate.actor, 0.3)  # the update between two batches
    td = observations()
    with torch.no_grad():
        now = deterministic_action(gate.actor.get_dist(td.clone()))
        before_actor = agents_actor(share_params)
        before_actor.load_state_dict(previous)
        before = deterministic_action(before_actor.get_dist(td.clone()))
    expected = action_distance_ratio(now, before)
    assert expected.shape == (ENVS, AGENTS)
    gate.tau.fill_(expected.median())
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        out = gate(td.clone())
    ratio, explore = out["agents", "ue_ratio"], out["agents", "ue_explore"]
    torch.testing.assert_close(ratio, expected, rtol=1e-5, atol=1e-7)
    assert torch.equal(explore, ratio >= gate.tau)
    assert 0 < int(explore.sum()) < ENVS * AGENTS  # some agents explore, others exploit
    exploit = ~explore
    torch.testing.assert_close(out["agents", "action"][exploit], now[exploit])
    # the stored log-prob is the density of the action taken, per agent state
    dist = gate.actor.build_dist_from_params(out.clone())
    torch.testing.assert_close(
        out["agents", "action_log_prob"], dist.log_prob(out["agents", "action"]), rtol=1e-4,
        atol=1e-4,
    )  # fmt: skip
    assert torch.equal(out["agents", "ue_batch"], torch.zeros(ENVS, AGENTS, dtype=torch.long))


def test_uncertainty_one_is_the_bare_multi_agent_actor_bit_for_bit(share_params):
    gate = UncertaintyGate(agents_actor(share_params))
    perturb_(gate.actor, 0.3)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        torch.manual_seed(5)
        bare = gate.actor(observations())
        torch.manual_seed(5)
        gated = gate(observations())  # tau = 0
    for key in (("agents", "action"), ("agents", "action_log_prob"), ("agents", "loc")):
        assert torch.equal(gated[key], bare[key]), key


def test_the_threshold_is_ranked_over_the_batchs_agent_states(share_params):
    gate = UncertaintyGate(agents_actor(share_params))
    scheduler = ThresholdScheduler(gate, uncertainty=0.7)
    perturb_(gate.actor, 0.3)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = gate(observations())
    ratios = batch["agents", "ue_ratio"]
    scheduler(batch)
    assert gate.tau.item() == exploration_threshold(ratios.reshape(-1), 0.7).item()
    # floor((1 - 0.7) * 24) = 7 of the 24 agent states lie below it
    assert int((ratios < gate.tau).sum()) == 7
    assert scheduler.stats["posterior_uncertainty"] == 1.0  # batch 0 explored everywhere
    assert int(gate.k) == 1
