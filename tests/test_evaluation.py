"""Test episodes split over processes are the episodes of one process."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import torch
from hydra import compose, initialize_config_dir

from recipes.builders.factories import make_actor, make_env, make_obs_norm
from recipes.evaluation.episodes import Evaluator, episode_blocks
from tests.recipe_helpers import ROOT, process_tree, recipe_command


def test_blocks_partition_the_episodes_contiguously():
    assert episode_blocks(100, 2) == [(0, 50), (50, 100)]
    assert episode_blocks(5, 3) == [(0, 1), (1, 3), (3, 5)]
    assert episode_blocks(3, 8) == [(0, 1), (1, 2), (2, 3)]  # never an empty block
    assert episode_blocks(7, 1) == [(0, 7)]


@pytest.mark.parametrize("workers", [2, 3])
def test_episodes_over_several_processes_give_the_returns_of_one(workers):
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=smoke", "eval.episodes=6"])
    torch.manual_seed(0)
    env = make_env(cfg.env.name, 1, cfg.env.max_episode_steps)
    norm = make_obs_norm(env)
    norm.update_(torch.randn(64, env.observation_spec["observation"].shape[-1]))
    actor = make_actor(cfg.policy, env, norm)
    env.close()
    results = {}
    for n in (1, workers):
        cfg.eval.workers = n
        episodes = Evaluator(cfg, seed=123)
        try:
            results[n] = episodes(actor, 60)
        finally:
            episodes.close()
    assert results[1].shape == (6,) and results[1].std() > 0  # different episodes per env
    torch.testing.assert_close(results[workers], results[1], rtol=0, atol=1e-4)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_evaluation_workers_end_when_the_trainer_is_killed(tmp_path):
    proc = subprocess.Popen(
        recipe_command(
            tmp_path,
            "eval.workers=2",
            "collector.total_frames=1000000",
        ),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline, workers = time.monotonic() + 60, set()
        while not workers and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            # spawned with the run, before any evaluation
            workers = {p for p, cmd in process_tree(proc.pid).items() if b"spawn_main" in cmd}
        assert workers, "no evaluation worker was started"
    finally:
        proc.kill()  # SIGKILL: no cleanup in the trainer
        proc.wait()
    # a worker still importing notices only once its imports end: slow on a loaded machine
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and any(os.path.exists(f"/proc/{w}") for w in workers):
        time.sleep(0.2)
    alive = [w for w in workers if os.path.exists(f"/proc/{w}")]
    for w in alive:  # do not leave them behind, even when the test fails
        os.kill(w, 9)
    assert not alive, "evaluation workers outlived the killed trainer"
