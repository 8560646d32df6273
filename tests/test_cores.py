"""Workers, threads and a sweep's parallel runs follow the cores available to the process."""

from __future__ import annotations

import os

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from recipes.runs.cores import available_cores, per_worker, register_resolvers, workers_for
from tests.recipe_helpers import ROOT


def test_workers_are_the_largest_divisor_of_the_envs_within_the_cores():
    assert [workers_for(32, c) for c in (1, 2, 3, 4, 6, 16, 64)] == [1, 2, 2, 4, 4, 16, 32]
    assert [workers_for(8, c) for c in (1, 2, 3, 16)] == [1, 2, 2, 8]
    assert workers_for(7, 4) == 1 and workers_for(1, 0) == 1
    assert per_worker(32, 4) == 8 and per_worker(8, 3) == pytest.approx(8 / 3)


def test_available_cores_is_the_affinity_not_the_machine():
    assert available_cores() == len(os.sched_getaffinity(0)) <= os.cpu_count()


def resolved(cores: set[int], *overrides: str, what: str = "job") -> dict:
    """The recipe's config resolved as ``--cfg job --resolve`` prints it (``what="hydra"``:
    Hydra's launcher config), with this thread pinned to ``cores`` while it resolves (the
    resolvers read the calling thread's affinity)."""
    register_resolvers()
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cores)
    try:
        with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
            cfg = compose("config", overrides=list(overrides), return_hydra_config=what == "hydra")
        node = cfg.hydra.launcher if what == "hydra" else cfg
        return OmegaConf.to_container(node, resolve=True)
    finally:
        os.sched_setaffinity(0, before)


def test_one_core_runs_every_env_in_one_worker_with_the_same_total():
    cfg = resolved({min(os.sched_getaffinity(0))}, "experiment=paper")
    assert (cfg["collector"]["workers"], cfg["env"]["num_envs"], cfg["threads"]["train"]) == (
        1,
        32,
        1,
    )
    sweep = resolved({min(os.sched_getaffinity(0))}, "experiment=paper_sweep", what="hydra")
    assert sweep["n_jobs"] == 1


@pytest.mark.skipif(available_cores() < 2, reason="needs 2 cores")
def test_two_cores_give_the_two_worker_defaults():
    two = set(sorted(os.sched_getaffinity(0))[:2])
    paper = resolved(two, "experiment=paper")
    assert (paper["collector"]["workers"], paper["env"]["num_envs"]) == (2, 16)
    assert (paper["threads"]["collect"], paper["threads"]["train"]) == (1, 2)
    standard = resolved(two, "experiment=standard")
    assert (standard["collector"]["workers"], standard["env"]["num_envs"]) == (2, 4)
    sweep = resolved(two, "experiment=standard_sweep", "env=ant")
    assert (sweep["collector"]["workers"], sweep["env"]["num_envs"], sweep["threads"]["train"]) == (
        1,
        8,
        1,
    )
    assert resolved(two, "experiment=standard_sweep", what="hydra")["n_jobs"] == 2


def test_set_values_win_over_the_cores():
    cfg = resolved({min(os.sched_getaffinity(0))}, "collector.workers=4", "threads.train=3")
    assert (cfg["collector"]["workers"], cfg["env"]["num_envs"], cfg["threads"]["train"]) == (
        4,
        8,
        3,
    )
