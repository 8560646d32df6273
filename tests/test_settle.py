"""The start-up heap leaves Python's full collections: once per process, after its first batch."""

import gc

import pytest
from omegaconf import OmegaConf

from recipes.builders.factories import make_collector
from recipes.builders.settle import SettleOnce
from tests.conftest import make_actor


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
