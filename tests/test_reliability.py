"""Crash safety, exact bookkeeping on resume, non-finite guards and bad checkpoints."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time

import pytest
import torch
from torchrl.envs import Transform

from tests.recipe_helpers import (  # noqa: F401
    ROOT,
    TIME_COLUMNS,
    process_tree,
    read_csv,
    recipe_command,
    recipe_module,
    run_in_process,
    run_recipe,
    run_recipe_here,
)

LONG = ("collector.total_frames=4096", "checkpoint.interval=256", "eval.interval=1024")


def _wait_for_a_random_moment(proc, metrics, rng) -> None:
    """Returns during start-up (a random 0.5-2.5 s in) or a random fraction of an iteration
    after a random one of the run's 16 iterations was logged: moments of the run's own
    progress, not of the machine's speed."""
    target = rng.randrange(16)
    if target == 0:
        time.sleep(rng.uniform(0.5, 2.5))
        return
    while proc.poll() is None:
        logged = metrics.read_text().count("\n") - 1 if metrics.exists() else 0
        if logged >= target:
            break
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, 0.2))


def test_sigkill_at_random_moments_then_resume(tmp_path):
    rng = random.Random(1234)
    interrupted = 0
    for trial in range(2):
        run_dir = tmp_path / f"trial{trial}"
        own = (*LONG, "ue.uncertainty=0.99", "optim.lr=0.001")  # not repeated on resume
        proc = subprocess.Popen(
            recipe_command(run_dir, *own),
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        _wait_for_a_random_moment(proc, run_dir / "metrics.csv", rng)
        interrupted += proc.poll() is None
        proc.kill()  # SIGKILL: no handler, no cleanup
        proc.wait()
        resumable = (run_dir / "checkpoint.pt").exists()
        if resumable:
            torch.load(run_dir / "checkpoint.pt", weights_only=False)  # never torn
        run_recipe_here(run_dir, *((*LONG, "resume=true") if resumable else own))
        metrics = read_csv(run_dir / "metrics.csv")
        assert [int(r["iteration"]) for r in metrics] == list(range(1, 17)), trial
        assert {(r["uncertainty"], r["lr"]) for r in metrics} == {("0.99", "0.001")}
        assert [int(r["frames"]) for r in metrics] == [256 * i for i in range(1, 17)]
        assert [int(r["frames"]) for r in read_csv(run_dir / "test.csv")] == [
            1024,
            2048,
            3072,
            4096,
        ]
        state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
        assert state["frames"] == 4096 and int(state["scheduler"]["k"]) == 16
    assert interrupted >= 1  # a kill landed while the run was working


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_no_process_outlives_a_killed_trainer(tmp_path):
    overrides = ("collector.workers=2", "eval.workers=2", "collector.total_frames=1000000")
    proc = subprocess.Popen(
        recipe_command(tmp_path, *overrides),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    metrics = tmp_path / "metrics.csv"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if metrics.exists() and read_csv(metrics):
                break  # the collector's workers have delivered a batch
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before it could be killed"
        below = process_tree(proc.pid)
    finally:
        proc.kill()  # SIGKILL: no cleanup in the trainer
        proc.wait()
    # run as a script, the collector's workers fork from a forkserver (start-up), the
    # evaluation workers are spawned
    assert any(b"multiprocessing.forkserver" in cmd for cmd in below.values()), below
    assert any(b"spawn_main" in cmd for cmd in below.values()), below
    # a worker killed mid-import notices only once its imports end: slow on a loaded machine
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and any(os.path.exists(f"/proc/{p}") for p in below):
        time.sleep(0.2)
    assert [p for p in below if os.path.exists(f"/proc/{p}")] == []


def test_resumed_run_matches_uninterrupted_run_up_to_the_checkpoint(tmp_path):
    schedule = "policy.annealing_frames=1024"
    run_recipe_here(tmp_path / "whole", schedule)
    run_recipe_here(tmp_path / "split", schedule, "collector.total_frames=512")
    checkpoint = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=False)
    run_recipe_here(tmp_path / "split", schedule, "resume=true")

    whole = read_csv(tmp_path / "whole" / "metrics.csv")
    split = read_csv(tmp_path / "split" / "metrics.csv")
    assert [r["iteration"] for r in whole] == [r["iteration"] for r in split]
    assert [r["frames"] for r in whole] == [r["frames"] for r in split]
    for a, b in zip(whole[:2], split[:2], strict=True):  # before the checkpoint: identical
        assert {k: v for k, v in a.items() if k not in TIME_COLUMNS} == {
            k: v for k, v in b.items() if k not in TIME_COLUMNS
        }
    # the gate state at the checkpoint is the uninterrupted run's: the first resumed batch is
    # gated with the same tau_3 (the envs restart their episodes, so later values differ)
    assert split[2]["tau"] == whole[2]["tau"]
    assert float(split[2]["tau"]) == pytest.approx(checkpoint["gate"]["tau"].item(), rel=1e-5)
    assert (
        read_csv(tmp_path / "whole" / "test.csv")[0] == read_csv(tmp_path / "split" / "test.csv")[0]
    )


class NaNRewardAfter(Transform):
    """Turns rewards into NaN after ``after`` env steps (fault injection)."""

    def __init__(self, after: int):
        super().__init__()
        self.after, self.calls = after, 0

    def _step(self, tensordict, next_tensordict):
        self.calls += 1
        if self.calls > self.after:
            next_tensordict.set("reward", torch.full_like(next_tensordict["reward"], float("nan")))
        return next_tensordict


def test_nan_reward_stops_the_run_naming_iteration_and_quantity(
    recipe_module,  # noqa: F811
    tmp_path,
    monkeypatch,
):
    from recipes.builders import factories

    make_env = factories.make_env

    def poisoned(*args, **kwargs):
        env = make_env(*args, **kwargs)
        return env.append_transform(NaNRewardAfter(300))  # 2 envs x 128 steps a batch: batch 3

    monkeypatch.setattr(factories, "make_env", poisoned)
    code, stderr = run_in_process(recipe_module, tmp_path)
    assert code == 3
    assert "error: iteration 3: rewards holds" in stderr and "non-finite" in stderr
    assert [int(r["iteration"]) for r in read_csv(tmp_path / "metrics.csv")] == [1, 2]
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)  # the last good one
    assert state["iteration"] == 2


def test_nan_loss_stops_the_run(recipe_module, tmp_path, monkeypatch):  # noqa: F811
    make_loss = recipe_module.make_loss

    def poisoned(*args, **kwargs):
        loss = make_loss(*args, **kwargs)
        calls = {"n": 0}
        original = loss.forward

        def nan_after(td):
            calls["n"] += 1
            out = original(td)
            if calls["n"] > 5:  # smoke: 2 epochs x 2 minibatches per iteration -> iteration 2
                out.set("loss_objective", out["loss_objective"] * float("nan"))
            return out

        loss.forward = nan_after
        return loss

    monkeypatch.setattr(recipe_module, "make_loss", poisoned)
    code, stderr = run_in_process(recipe_module, tmp_path)
    assert code == 3 and "error: iteration 2: loss holds 1 non-finite value(s)" in stderr
    assert [int(r["iteration"]) for r in read_csv(tmp_path / "metrics.csv")] == [1]


def test_corrupt_checkpoint_gives_a_clear_error(tmp_path):
    run_recipe_here(
        tmp_path, "collector.total_frames=256", "eval.interval=256", "checkpoint.interval=256"
    )
    (tmp_path / "checkpoint.pt").write_bytes(b"\x00not a checkpoint")
    proc = run_recipe_here(tmp_path, "resume=true", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "cannot resume" in proc.stderr and "unreadable" in proc.stderr


def test_incompatible_checkpoint_gives_a_clear_error(tmp_path):
    run_recipe_here(
        tmp_path, "collector.total_frames=256", "eval.interval=256", "checkpoint.interval=256"
    )
    before = (tmp_path / "config.yaml").read_text()
    proc = run_recipe_here(tmp_path, "resume=true", "policy.hidden=[32]", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "written with policy.hidden=[16], this run has policy.hidden=[32]" in proc.stderr
    assert (tmp_path / "config.yaml").read_text() == before


def test_fresh_run_discards_tables_of_a_run_killed_before_its_first_checkpoint(tmp_path):
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "metrics.csv").write_text("iteration,frames,stale\n1,256,x\n")
    run_recipe_here(
        tmp_path, "collector.total_frames=512", "eval.interval=512", "checkpoint.interval=512"
    )
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2] and "stale" not in metrics[0]


def test_torn_csv_row_is_dropped_on_resume(tmp_path):
    run_recipe_here(
        tmp_path, "collector.total_frames=512", "eval.interval=512", "checkpoint.interval=512",
        "policy.annealing_frames=1024",
    )  # fmt: skip
    with (tmp_path / "metrics.csv").open("a") as f:
        f.write("3,768,0.5")  # a crash mid-write
    run_recipe_here(
        tmp_path, "collector.total_frames=768", "policy.annealing_frames=1024", "resume=true"
    )
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2, 3]
    assert all(None not in r.values() for r in metrics)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
