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


def agents_actor(share_params: bool, seed: int = 0, group: str = "agents") -> ProbabilisticActor:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=OBS, n_agent_outputs=2 * ACT, n_agents=AGENTS, centralised=False,
            share_params=share_params, depth=1, num_cells=16,
        ),
        NormalParamExtractor(),
    )  # fmt: skip
    module = TensorDictModule(
        net, in_keys=[(group, "observation")], out_keys=[(group, "loc"), (group, "scale")]
    )
    spec = Composite({group: Composite(action=Bounded(-1, 1, (AGENTS, ACT)), shape=(AGENTS,))})
    return ProbabilisticActor(
        module,
        spec=spec,
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -torch.ones(ACT), "high": torch.ones(ACT)},
        return_log_prob=True,
    )


def observations(seed: int = 1, groups: tuple[str, ...] = ("agents",)) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            group: TensorDict(
                {"observation": torch.randn(ENVS, AGENTS, OBS, generator=gen)},
                batch_size=[ENVS, AGENTS],
            )
            for group in groups
        },
        batch_size=[ENVS],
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


def test_two_agent_groups_get_a_gate_a_scheduler_and_a_tau_each():
    """Rule 14: one policy per group, so one gate and one scheduler per group, each ranking
    its own group's agent states."""
    from torchrl.envs import Compose

    gates = {g: UncertaintyGate(agents_actor(g == "red", seed=i, group=g))
             for i, g in enumerate(("red", "blue"))}  # fmt: skip
    schedulers = Compose(*(ThresholdScheduler(gate, uncertainty=0.7) for gate in gates.values()))
    for gate in gates.values():
        perturb_(gate.actor, 0.3)
    batch = observations(groups=("red", "blue"))
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        for gate in gates.values():
            batch = gate(batch)
    schedulers(batch)
    taus = {}
    for group, gate in gates.items():
        assert gate.ratio_key == (group, "ue_ratio")
        ratios = batch[group, "ue_ratio"]
        assert ratios.shape == (ENVS, AGENTS)
        taus[group] = gate.tau.item()
        assert taus[group] == exploration_threshold(ratios.reshape(-1), 0.7).item()
        assert int(gate.k) == 1
    assert taus["red"] != taus["blue"]  # not one tau over both groups


vmas = pytest.importorskip("vmas")


def navigation(seed: int = 0):
    from torchrl.envs.libs.vmas import VmasEnv

    return VmasEnv(
        scenario="navigation", num_envs=4, continuous_actions=True, max_steps=20,
        device="cpu", seed=seed, n_agents=AGENTS,
    )  # fmt: skip


def vmas_actor(env, share_params: bool, seed: int = 0) -> ProbabilisticActor:
    """TorchRL's MAPPO/IPPO policy: MultiAgentMLP + NormalParamExtractor, TanhNormal on the
    env's action spec."""
    torch.manual_seed(seed)
    obs = env.observation_spec["agents", "observation"].shape[-1]
    act = env.full_action_spec_unbatched["agents", "action"]
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs, n_agent_outputs=2 * act.shape[-1], n_agents=AGENTS,
            centralised=False, share_params=share_params, depth=1, num_cells=16,
        ),
        NormalParamExtractor(),
    )  # fmt: skip
    return ProbabilisticActor(
        TensorDictModule(
            net,
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "loc"), ("agents", "scale")],
        ),
        spec=env.full_action_spec_unbatched,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[env.action_key],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": act.space.low, "high": act.space.high},
        return_log_prob=True,
    )


def collect(gate, postproc, batches: int = 4, frames: int = 80):
    from torchrl.collectors import Collector

    collector = Collector(
        navigation, gate, frames_per_batch=frames, total_frames=frames * batches,
        postproc=postproc, auto_register_policy_transforms=False,
    )  # fmt: skip
    collector.set_seed(0)
    # after construction: a collector runs its policy once there, and the gate samples where
    # the bare actor (exploration type unset) takes its deterministic action
    torch.manual_seed(3)
    out = []
    try:
        for k, data in enumerate(collector):
            out.append(data)
            perturb_(getattr(gate, "actor", gate), 0.05, seed=k)  # stands in for the optimiser
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    return out


def test_ppo_ue_on_vmas_per_agent_state(share_params):
    env = navigation()
    gate = UncertaintyGate(vmas_actor(env, share_params))
    env.close()
    scheduler = ThresholdScheduler(gate, uncertainty=0.6)
    taus = []

    def schedule(batch):
        taus.append(gate.tau.item())  # tau_k, before the scheduler sets tau_{k+1}
        out = scheduler(batch)
        ratios = batch["agents", "ue_ratio"]
        assert ratios.shape == (*batch.batch_size, AGENTS)
        assert gate.tau.item() == exploration_threshold(ratios.reshape(-1), 0.6).item()
        return out

    for k, data in enumerate(collect(gate, schedule)):
        ratio, explore = data["agents", "ue_ratio"], data["agents", "ue_explore"]
        assert torch.equal(explore, ratio >= taus[k]), f"batch {k}"
        assert int(data["agents", "ue_batch"].min()) == int(data["agents", "ue_batch"].max()) == k
        # batch 0's ratios are all 0 (snapshot = actor), so tau_1 = 0: the gate engages from
        # tau_2 on, per agent state
        if k >= 2:
            assert 0 < int(explore.sum()) < explore.numel()
    assert int(scheduler.k) == 4 and 0 < taus[-1] < float("inf")


def test_uncertainty_one_on_vmas_is_the_bare_actor_bit_for_bit():
    env = navigation()
    actor = vmas_actor(env, True)
    env.close()
    bare_actor = vmas_actor(navigation(), True)
    gate = UncertaintyGate(actor)
    gated = collect(gate, ThresholdScheduler(gate, uncertainty=1.0))
    bare = collect(bare_actor, None)
    for a, b in zip(gated, bare, strict=True):
        for key in (
            ("agents", "action"),
            ("agents", "action_log_prob"),
            ("next", "agents", "reward"),
        ):
            assert torch.equal(a[key], b[key]), key


def test_the_scheduler_and_agent_dones_compose_in_either_order():
    """The collector's postproc of the multi-agent recipe: the env's done flags expanded to the
    agents (AgentDones) and the scheduler, in a Compose; neither reads what the other writes,
    so both orders give the same batches and thresholds."""
    from torchrl.envs import Compose

    from recipes.builders.agent_dones import AgentDones

    runs = []
    for order in ("dones first", "scheduler first"):
        env = navigation()
        gate = UncertaintyGate(vmas_actor(env, True))
        env.close()
        scheduler = ThresholdScheduler(gate, uncertainty=0.6)
        dones = AgentDones(("agents", "reward"), ("done", "terminated"))
        parts = (dones, scheduler) if order == "dones first" else (scheduler, dones)
        batches = collect(gate, Compose(*parts))  # 4 envs x 20 steps: each episode ends
        runs.append((batches, gate.tau.item()))
        for data in batches:
            shape = data["next", "agents", "reward"].shape
            for key in ("done", "terminated"):
                flags = data["next", "agents", key]
                assert flags.shape == shape
                assert torch.equal(flags, data["next", key].unsqueeze(-2).expand(shape))
            assert data["next", "agents", "done"].any()  # the episodes end in the batch
    (first, tau_first), (second, tau_second) = runs
    assert tau_first == tau_second > 0
    for a, b in zip(first, second, strict=True):
        assert (a == b).all()
