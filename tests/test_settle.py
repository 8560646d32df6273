"""A process settles once per run, after its first batch: its start-up heap leaves Python's full
collections, and a collector worker's compiled policy checks only the guards between its traces."""

import gc

import pytest
import torch
from omegaconf import OmegaConf

from recipes.builders.compiled_policy import CompiledOnInputs, start_deferred_compiles
from recipes.builders.factories import (
    SettleAfterCompile,
    collector_hooks,
    make_collector,
    settle_hook,
    trainer_settle,
)
from recipes.builders.settle import SettleOnce
from tests.conftest import make_actor
from tests.test_compiled_policy import assert_same, collect, moved_gate


@pytest.fixture
def unfrozen():
    gc.unfreeze()
    yield
    gc.unfreeze()


def test_the_hook_freezes_the_heap_at_its_first_call_only(unfrozen):
    hook = SettleOnce()
    assert gc.get_freeze_count() == 0
    hook(None)
    frozen = gc.get_freeze_count()
    assert frozen > 1000  # every module, function and class of the test process
    later = [[i] for i in range(5000)]  # objects made after the first batch stay collectable
    hook(None)  # (frozen objects may still die: the count can only shrink)
    assert gc.get_freeze_count() <= frozen and len(later) == 5000


def test_the_recipe_collector_freezes_its_process_after_the_first_batch(unfrozen):
    """One worker: the collector runs in this process, and its hook freezes it once the first
    batch is out (with workers, each worker's own copy of the hook does the same)."""
    env = OmegaConf.create({"name": "Pendulum-v1", "num_envs": 2, "max_episode_steps": 50})
    collector_cfg = OmegaConf.create({"frames_per_batch": 32, "workers": 1})
    actor = make_actor(distribution="normal", obs_dim=3, act_dim=1)
    collector = make_collector(env, collector_cfg, actor, total_frames=64, postproc=None, seed=0)
    try:
        batches = iter(collector)
        assert gc.get_freeze_count() == 0  # nothing frozen before a batch
        next(batches)
        frozen = gc.get_freeze_count()
        assert frozen > 0
        later = [[i] for i in range(5000)]
        next(batches)
        assert gc.get_freeze_count() <= frozen and len(later) == 5000
    finally:
        collector.shutdown()


@pytest.fixture
def default_stance():
    yield
    torch.compiler.set_stance("default")  # skip_guard_eval_unsafe back to False


def _recompiles(fn) -> bool:
    """Whether ``fn`` can still be compiled for a second input shape (a recompilation), which
    the narrowed stance refuses."""
    try:
        fn(torch.zeros(3))
    except RuntimeError as err:
        assert "skip_guard_eval_unsafe" in str(err)
        return False
    return True


def test_narrowing_the_guards_once_and_restoring_the_stance(unfrozen, default_stance):
    calls = []
    stance = torch.compiler.set_stance

    def recording(*args, **kwargs):
        calls.append((args, kwargs))
        return stance(*args, **kwargs)

    fn = torch.compile(lambda x: x * 2, backend="eager")
    fn(torch.zeros(2))
    with SettleOnce(narrow_guards=True) as hook, pytest.MonkeyPatch.context() as patch:
        patch.setattr(torch.compiler, "set_stance", recording)
        hook(None)
        hook(None)
        assert not _recompiles(fn)  # narrowed: a new input shape is refused, not run stale
    assert _recompiles(fn)  # the stance as it was before the block
    assert calls == [(("default",), {"skip_guard_eval_unsafe": True})]
    with SettleOnce() as hook:
        hook(None)
        assert _recompiles(torch.compile(lambda x: x + 1, backend="eager"))


def test_only_compiling_workers_narrow_their_guards():
    assert settle_hook({"mode": None}, workers=2).narrow_guards
    assert settle_hook({}, workers=2).narrow_guards  # TorchRL: a mapping compiles
    assert not settle_hook(False, workers=2).narrow_guards
    assert not settle_hook(None, workers=2).narrow_guards
    # one worker collects in the trainer's process, whose gradient step compiles too
    assert not settle_hook({"mode": None}, workers=1).narrow_guards


def test_the_trainer_narrows_its_guards_unless_it_runs_a_compiled_policy():
    assert trainer_settle(False, workers=1).narrow_guards  # its compiled step alone
    assert trainer_settle(True, workers=2).narrow_guards  # the policy compiles in the workers
    # the collector's compiled policy in the trainer's process re-traces as tensordict's
    # tensorclass memo grows (updates, evaluations): never warmed up on all its inputs
    assert not trainer_settle(True, workers=1).narrow_guards
    assert not trainer_settle(False, workers=1, narrow_guards=False).narrow_guards


def _compiled_gate_batches(hook) -> list:
    """Three batches of a gate compiled as the recipe compiles it, in a one-process Collector
    (``tests/test_compiled_policy.py``'s), the actor moved in place between batches."""
    gate = moved_gate()
    return collect(CompiledOnInputs(gate, mode=None), gate, post_collect_hook=hook)


def test_a_compiled_policy_collects_the_same_with_its_guards_narrowed(unfrozen, default_stance):
    """After the first batch the compiled gate has seen every input it gets: checking only the
    guards between its traces changes no value (weights and threshold moving in place)."""
    plain = _compiled_gate_batches(SettleOnce())
    narrowed = _compiled_gate_batches(SettleOnce(narrow_guards=True))
    assert len(plain) == len(narrowed) == 3
    for a, b in zip(plain, narrowed, strict=True):
        assert (a == b).all(), "the narrowed guards changed a collected value"
    assert plain[2]["ue_explore"].float().mean() < 1  # tau moved: the gate gated


def test_workers_compile_between_their_first_two_batches():
    hooks = collector_hooks({"mode": None}, workers=2)
    assert hooks["post_collect_hook"] is start_deferred_compiles
    assert isinstance(hooks["pre_collect_hook"], SettleAfterCompile)
    assert hooks["pre_collect_hook"].settle.narrow_guards
    assert not collector_hooks({}, workers=2, narrow_guards=False)[
        "pre_collect_hook"
    ].settle.narrow_guards
    # one worker: the collector shares the trainer's process, and the compile its update's time
    (in_trainer,) = collector_hooks({"mode": None}, workers=1).values()
    assert isinstance(in_trainer, SettleOnce) and not in_trainer.narrow_guards
    (eager,) = collector_hooks(False, workers=2).values()
    assert isinstance(eager, SettleOnce) and not eager.narrow_guards


def _deferred_gate_batches(narrow_guards: bool) -> list:
    """:func:`_compiled_gate_batches` with the policy and the hooks of a worker."""
    gate = moved_gate()
    hooks = collector_hooks({"mode": None}, workers=2, narrow_guards=narrow_guards)
    return collect(CompiledOnInputs(gate, deferred=True, mode=None), gate, **hooks)


def test_a_deferred_compile_settles_once_compiled_and_its_narrowed_guards_change_no_value(
    unfrozen, default_stance
):
    plain = _deferred_gate_batches(narrow_guards=False)
    assert gc.get_freeze_count() > 0  # settled before the second batch
    gc.unfreeze()
    narrowed = _deferred_gate_batches(narrow_guards=True)
    assert_same(narrowed, plain)
    assert narrowed[2]["ue_explore"].float().mean() < 1  # tau moved: the gate gated
