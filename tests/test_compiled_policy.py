"""The recipe's compiled policy (``compile.policy``): the gate compiled on the entries it reads
collects what TorchRL's ``Collector(compile_policy=...)`` collects, tracing once."""

from __future__ import annotations

import copy
import pickle
import threading

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from recipes.builders.compiled_policy import (
    CompiledOnInputs,
    finish_deferred_compiles,
    start_deferred_compiles,
)
from recipes.builders.factories import make_env
from tests.conftest import make_actor, perturb_
from torchrl_ue import UncertaintyGate

FRAMES, BATCHES = 32, 3


@pytest.fixture(autouse=True)
def fresh_compiler():
    """Each test compiles the gate's ``forward`` with backends of its own, each a cache entry
    of that one code object: cleared after the test, so that later tests in the process meet
    Dynamo's recompile limit no sooner than they would without these."""
    yield
    torch.compiler.reset()


def moved_gate(seed: int = 0) -> UncertaintyGate:
    """A gate whose actor moved from its snapshot (real ratios) and a threshold that splits
    the states."""
    torch.manual_seed(seed)
    gate = UncertaintyGate(make_actor(distribution="tanh_normal", obs_dim=3, act_dim=1))
    perturb_(gate.actor, 0.1, seed=seed)
    gate.tau.fill_(0.5)
    return gate


def collect(policy, gate, **kwargs) -> list:
    """Three batches of a one-process Collector on two Pendulums, the actor moved in place
    between batches as an update moves it."""
    collector = Collector(
        make_env("Pendulum-v1", 2, 50, seed=0), policy, frames_per_batch=FRAMES,
        total_frames=FRAMES * BATCHES, env_device="cpu", policy_device="cpu",
        storing_device="cpu", auto_register_policy_transforms=False, **kwargs,
    )  # fmt: skip
    collector.set_seed(0)
    torch.manual_seed(0)
    batches = []
    try:
        for batch in collector:
            batches.append(batch.exclude("collector").clone())
            perturb_(gate.actor, 0.05, seed=len(batches))
    finally:
        collector.shutdown()
    return batches


def assert_same(got: list, expected: list) -> None:
    assert len(got) == len(expected) == BATCHES
    for k, (a, b) in enumerate(zip(got, expected)):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in b.keys(True, True):
            assert torch.equal(a[key], b[key]), f"batch {k}: {key} differs"


def counting_backend(graphs: list, threads: list | None = None):
    """A ``torch.compile`` backend that runs each traced graph as it is and counts them (and
    the threads that compiled them)."""

    def backend(gm, example_inputs):
        graphs.append(gm)
        if threads is not None:
            threads.append(threading.current_thread())
        return gm.forward

    return backend


def test_it_collects_what_the_collectors_compile_policy_collects():
    gate = moved_gate()
    expected = collect(gate, gate, compile_policy={"mode": None})
    gate = moved_gate()
    got = collect(CompiledOnInputs(gate, mode=None), gate)
    assert_same(got, expected)
    explore = torch.cat([b["ue_explore"].flatten() for b in got])
    assert explore.any() and not explore.all()  # gated for real: some states take the mean


def test_it_traces_the_gate_once_where_the_collector_traces_it_twice():
    ours, theirs = [], []
    gate = moved_gate()
    collect(CompiledOnInputs(gate, backend=counting_backend(ours)), gate)
    gate = moved_gate()
    collect(gate, gate, compile_policy={"backend": counting_backend(theirs)})
    # the reset's carrier lacks the policy's outputs, every later step's carries them
    assert len(ours) == 1 and len(theirs) == 2


def test_it_registers_the_collector_with_the_gate_and_copies_without_its_compiled_code():
    gate = moved_gate()
    policy = CompiledOnInputs(gate, backend="eager")
    collector = Collector(
        make_env("Pendulum-v1", 2, 50, seed=0), policy, frames_per_batch=FRAMES,
        total_frames=FRAMES, auto_register_policy_transforms=False,
    )  # fmt: skip
    collector.shutdown()
    assert gate.frames_per_batch() == FRAMES  # the gate's one unscheduled-gate warning
    assert policy.compiled is not None  # made at the collector's first (eager) call
    copied = pickle.loads(pickle.dumps(policy))
    assert copied.compiled is None  # each process compiles its own
    # nor does a copy call the original's compiled code (a collector's copy on another device)
    assert copy.deepcopy(policy).compiled is None
    obs = TensorDict({"observation": torch.randn(4, 3)}, batch_size=[4])
    with set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(1)
        a = gate(obs.clone())
        torch.manual_seed(1)
        b = copied(obs.clone())  # its first call: eager, as the collector's compile_policy's
    assert set(b.keys()) == {"observation", *gate.out_keys}
    for key in gate.out_keys:
        assert torch.equal(a[key], b[key])


def between_batches() -> dict:
    """A deferred ``CompiledOnInputs``' hooks as ``make_collector`` sets them for a worker, less
    the settling (``collector_hooks``' ``SettleAfterCompile`` would freeze this test process's
    heap; ``tests/test_settle.py`` runs the hooks as they are)."""
    return {
        "post_collect_hook": start_deferred_compiles,
        "pre_collect_hook": lambda: finish_deferred_compiles() and None,
    }


def test_deferred_it_collects_the_first_batch_eagerly_and_compiles_once_in_a_thread():
    graphs, threads = [], []
    gate = moved_gate()
    expected = collect(CompiledOnInputs(gate, backend=counting_backend([])), gate)
    gate = moved_gate()
    policy = CompiledOnInputs(gate, deferred=True, backend=counting_backend(graphs, threads))
    got = collect(policy, gate, **between_batches())
    # the throwaway compiling call drew from a random state restored after it: the later
    # batches' exploration noise is the stream the undeferred policy drew
    assert_same(got, expected)
    assert len(graphs) == 1 and threads[0] is not threading.main_thread()
    assert policy.compiling is None  # joined before the second batch


def test_deferred_it_raises_what_its_compile_raised_at_the_next_call():
    def failing(gm, example_inputs):
        raise RuntimeError("no compiler here")

    gate = moved_gate()
    policy = CompiledOnInputs(gate, deferred=True, backend=failing)
    obs = TensorDict({"observation": torch.randn(4, 3)}, batch_size=[4])
    with set_exploration_type(ExplorationType.RANDOM):
        policy(obs.clone())  # eager: nothing compiled yet
        assert policy.compiled is None
        start_deferred_compiles()
        with pytest.raises(Exception, match="no compiler here"):
            policy(obs.clone())
