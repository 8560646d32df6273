"""PPO-UE in every TorchRL collector: it runs exactly as docs/algorithm.md states, or it refuses
at construction or on the first batch with one line naming what to use instead."""

from __future__ import annotations

import copy
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import (
    Compose,
    GymEnv,
    ObservationNorm,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    VecNormV2,
)

from tests.conftest import make_actor, make_pendulum_env, perturb_, use_forkserver
from tests.test_collection import expected_tau
from torchrl_ue import ThresholdScheduler, UncertaintyGate
from torchrl_ue.functional import action_distance_ratio
from torchrl_ue.gate import deterministic_action

ROOT = Path(__file__).resolve().parents[1]
FRAMES, BATCHES, U = 80, 4, "0.5"


def pendulum_gate():
    return UncertaintyGate(make_actor("tanh_normal", obs_dim=3, act_dim=1, annealed_scale=True))


def free_port() -> int:
    """A TCP port free now: the torch.distributed backends default to one fixed port, which two
    test processes would share."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def build(kind: str, gate, postproc):
    kwargs = {
        "frames_per_batch": FRAMES,
        "total_frames": FRAMES * BATCHES,
        "postproc": postproc,
        "auto_register_policy_transforms": False,
    }
    two = [make_pendulum_env, make_pendulum_env]
    if kind == "Collector":
        return Collector(make_pendulum_env, gate, **kwargs)
    if kind == "Collector:compile_policy":  # the recipe's compile.policy
        return Collector(make_pendulum_env, gate, compile_policy=True, **kwargs)
    if kind == "MultiSyncCollector-1":
        return MultiSyncCollector([make_pendulum_env], gate, **kwargs)
    if kind == "MultiSyncCollector-2":
        return MultiSyncCollector(two, gate, **kwargs)
    if kind == "MultiAsyncCollector-2":
        return MultiAsyncCollector(two, gate, **kwargs)
    backend, _, sync = kind.removeprefix("backend=").partition(":")
    extra = {} if sync == "" else {"sync": sync == "sync"}
    if backend in ("distributed", "rpc"):  # local worker processes, no outside service
        extra["backend_options"] = {"launcher": "mp", "tcp_port": free_port()}
        del kwargs["auto_register_policy_transforms"]  # not a keyword of these collectors
    return Collector(two, gate, backend=backend, **extra, **kwargs)


def collect_and_check(collector, gate, sched):
    """Runs the collector as a trainer would and checks each batch against the rules from the
    trainer's side: the mask from the batch's own tau_k, the ratios from theta_k and
    theta_{k-1} (recomputed here), tau_{k+1} ranked from batch k, statistics in `sched`."""
    prev = copy.deepcopy(gate.actor)  # theta_{k-1}, kept by the test itself
    tau_k = 0.0
    try:
        for k, data in enumerate(collector):
            ratios, explore = data["ue_ratio"], data["ue_explore"]
            assert data.numel() == FRAMES
            assert torch.equal(explore, ratios >= tau_k), f"batch {k}: mask is not r >= tau_k"
            with torch.no_grad():
                obs = TensorDict({"observation": data["observation"]}, data.batch_size)
                now = deterministic_action(gate.actor.get_dist(obs.clone()))
                before = deterministic_action(prev.get_dist(obs.clone()))
            # batched here, per step there: the actions agree up to float rounding (~1e-6),
            # which moves a ratio by about r * 1e-6 / |a_prev| (seen: 2.3e-2 relative at
            # r = 21,500), so each state's tolerance grows as its previous action nears zero;
            # a stale snapshot or actor is off by far more
            expected = action_distance_ratio(now, before)
            rtol = 1e-2 + 1e-6 / before.norm(dim=-1).clamp_min(1e-8)
            off = (ratios - expected).abs() > rtol * expected.abs() + 1e-5
            assert not off.any(), f"batch {k}: ratios {ratios[off]} != recomputed {expected[off]}"
            assert gate.tau.item() == pytest.approx(expected_tau(ratios, U))
            assert sched.stats["k"] == k and sched.stats["tau"] == pytest.approx(tau_k)
            assert int(data["ue_batch"].min()) == int(data["ue_batch"].max()) == k
            tau_k = gate.tau.item()
            prev.load_state_dict(gate.actor.state_dict())
            perturb_(gate.actor, 0.05, seed=k)  # stands in for the optimiser
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert int(sched.k) == BATCHES and int(gate.k) == BATCHES
    assert 0.0 < tau_k < float("inf")  # it gated for real


SYNCHRONOUS = [
    "Collector",
    "Collector:compile_policy",
    "MultiSyncCollector-1",
    "MultiSyncCollector-2",
    "backend=process:sync",
    "backend=direct",
]


@pytest.mark.parametrize("kind", SYNCHRONOUS)
def test_synchronous_collectors_run_ppo_ue_exactly(kind):
    torch.manual_seed(0)
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=float(U))
    traced = []  # whether torch.compile traced the gate (the hook runs while it traces)
    if kind.startswith("Collector"):  # in this process (a hook would not pickle to workers)
        gate.register_forward_pre_hook(lambda *_: traced.append(torch.compiler.is_compiling()))
    collector = build(kind if kind != "backend=direct" else "Collector", gate, sched)
    collector.set_seed(0)
    collect_and_check(collector, gate, sched)
    assert any(traced) == (kind == "Collector:compile_policy")


def gym_pendulum(transform=None):
    """TorchRL's own GymEnv (one Pendulum), with the step count and return, and ``transform``."""
    env = TransformedEnv(GymEnv("Pendulum-v1"), Compose(StepCounter(40), RewardSum()))
    if transform is not None:
        env.append_transform(transform)
    env.set_seed(0)
    return env


ENVS = {
    "GymEnv": gym_pendulum,
    "SerialEnv-2": lambda: SerialEnv(2, gym_pendulum),
    "ParallelEnv-2": lambda: ParallelEnv(2, gym_pendulum, mp_start_method="spawn"),
    "VecNormV2": lambda: gym_pendulum(VecNormV2(in_keys=["observation"], decay=0.99, eps=1e-4)),
    "ObservationNorm": lambda: gym_pendulum(
        ObservationNorm(loc=0.5, scale=2.0, in_keys=["observation"])
    ),
}


@pytest.mark.parametrize("kind", sorted(ENVS))
def test_torchrl_envs_and_transforms_run_ppo_ue_exactly(kind):
    """The gate in a Collector over TorchRL's own envs and normalisation transforms: the
    ratios are those of the (normalised) observations the policy saw."""
    torch.manual_seed(0)
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=float(U))
    collector = Collector(
        ENVS[kind],
        gate,
        frames_per_batch=FRAMES,
        total_frames=FRAMES * BATCHES,
        postproc=sched,
        auto_register_policy_transforms=False,
    )
    collect_and_check(collector, gate, sched)


# MultiAsyncCollector and backend=process by hand: tests/test_refusals.py (each in a process of
# its own, which must also exit at once)
ASYNCHRONOUS = ["backend=process:async"]


@pytest.mark.parametrize("kind", ASYNCHRONOUS)
def test_asynchronous_collectors_are_refused_at_construction(kind):
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=float(U))
    with pytest.raises(TypeError, match="cannot be copied.*MultiSyncCollector") as err:
        build(kind, gate, sched)
    assert "\n" not in str(err.value)


def test_async_collection_through_a_function_postproc_never_yields_a_stale_batch():
    """The scheduler wrapped in a function is not copied, so MultiAsyncCollector runs; every
    batch it yields is checked step by step, and a batch gated by an earlier state stops it."""
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=float(U))
    collector = build("MultiAsyncCollector-2", gate, lambda td: sched(td))
    yielded = run_until_refused(collector, gate)
    for k, data in enumerate(yielded):  # whatever got through was gated by its own batch's state
        assert int(data["ue_batch"].min()) == int(data["ue_batch"].max()) == k


def test_an_unscheduled_gate_warns_once_naming_the_scheduler():
    gate = pendulum_gate()
    collector = Collector(
        make_pendulum_env,
        gate,
        frames_per_batch=FRAMES,
        total_frames=FRAMES * 4,
        auto_register_policy_transforms=False,
    )
    try:
        with pytest.warns(UserWarning, match="plain PPO.*ThresholdScheduler") as record:
            for _ in collector:
                pass
    finally:
        collector.shutdown()
    assert sum("ThresholdScheduler" in str(w.message) for w in record) == 1


def test_a_scheduled_gate_does_not_warn():
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=0.9)
    collector = build("Collector", gate, sched)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message=".*UncertaintyGate.*")
            for _ in collector:
                pass
    finally:
        collector.shutdown()


def run_until_refused(collector, gate) -> list:
    """Iterates like a trainer; returns the batches yielded before a refusal (if any)."""
    yielded = []
    try:
        for k, data in enumerate(collector):
            yielded.append(data)
            perturb_(gate.actor, 0.05, seed=k)
            collector.update_policy_weights_()
    except RuntimeError as err:
        assert "synchronously" in str(err) and "\n" not in str(err), err
    finally:
        collector.shutdown()
    return yielded


@pytest.mark.parametrize("kind", ["backend=distributed:sync", "backend=rpc:sync"])
def test_torch_distributed_backends_run_ppo_ue_exactly_when_synchronous(kind):
    """Each in its own process: torch.distributed keeps one process group per process."""
    assert run_in_own_process(kind, "exact") == "exact"


def test_rpc_backend_asynchronous_never_yields_a_stale_batch():
    """Asynchronous RPC applies the postproc on the driver, uncopied: a batch gated by an
    earlier state is refused when it arrives (here, usually batch 1)."""
    assert run_in_own_process("backend=rpc:async", "until_refused") == "until_refused"


def run_in_own_process(kind: str, mode: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "tests.test_compose", kind, mode],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip().splitlines()[-1]


if __name__ == "__main__":  # one backend case, in a process of its own
    use_forkserver()  # its workers start as the in-process tests' do
    kind, mode = sys.argv[1], sys.argv[2]
    gate = pendulum_gate()
    sched = ThresholdScheduler(gate, uncertainty=float(U))
    collector = build(kind, gate, sched)
    if mode == "exact":
        collect_and_check(collector, gate, sched)
    else:
        for k, data in enumerate(run_until_refused(collector, gate)):
            assert int(data["ue_batch"].min()) == int(data["ue_batch"].max()) == k
    print(mode)
