"""One run lifecycle for every app (recipes/runs/lifecycle.py): a refused start changes no byte
of a run directory, and a resume continues the run as it was configured or refuses in one line."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from recipes.checks.toolkit import ConfigError
from recipes.runs.lifecycle import overridden_keys, resume_config
from recipes.runs.lock import RunLock
from tests.recipe_helpers import ROOT, read_csv, run_main_here, run_recipe_here

CONFIGS = ROOT / "configs"
RECIPE_GROUPS = {"env": "env", "objective": "loss", "log": "logger", "experiment": ""}
SHORT = ("collector.total_frames=512", "checkpoint.interval=256", "eval.interval=512")


def digest(run_dir: Path) -> dict[str, str]:
    """Every file below ``run_dir`` and a hash of its bytes."""
    return {
        str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file()
    }


def test_resume_takes_the_saved_config_and_refuses_an_override_that_changes_it():
    saved = {"ue": {"uncertainty": 0.99}, "optim": {"lr": 1e-3}, "threads": {"train": 2}}
    given = OmegaConf.create(
        {"ue": {"uncertainty": 0.96}, "optim": {"lr": 3e-4}, "threads": {"train": 1}, "new": 1}
    )
    cfg, changed = resume_config(given, saved, [], ["threads"], Path("R"))
    assert (cfg.ue.uncertainty, cfg.optim.lr, cfg.threads.train, cfg.new) == (0.99, 1e-3, 1, 1)
    assert changed == {"threads.train": (2, 1)}
    with pytest.raises(ConfigError) as refused:
        resume_config(given, saved, ["ue.uncertainty"], ["threads"], Path("R"))
    assert str(refused.value).startswith(
        "config error: ue.uncertainty=0.96 is invalid: 0.99, as the run in R was configured"
    )


def test_an_override_sets_its_key_and_a_group_option_the_keys_of_its_file():
    keys = overridden_keys(
        ["experiment=standard_sweep", "env=hopper", "optim.lr=1", "resume=true", "hydra.run.dir=x"],
        RECIPE_GROUPS,
        CONFIGS,
    )
    assert "optim.lr" in keys and "env.name" in keys and "resume" not in keys
    assert "optim.minibatch_size" in keys and "compile.loss" in keys  # standard, its sweep
    assert "ue.uncertainty" not in keys and not any(k.startswith("hydra") for k in keys)
    assert overridden_keys(["trainer=a2c_ue"], {"trainer": "trainer"}, CONFIGS) == ["trainer"]


def test_a_resume_without_overrides_keeps_the_runs_u_and_rate(tmp_path):
    run_recipe_here(tmp_path, *SHORT, "ue.uncertainty=0.99", "optim.lr=0.001")
    run_recipe_here(tmp_path, "resume=true", "collector.total_frames=1024")
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["frames"]) for r in metrics] == [256, 512, 768, 1024]
    assert {(r["uncertainty"], r["lr"]) for r in metrics} == {("0.99", "0.001")}
    assert OmegaConf.load(tmp_path / "config.yaml").ue.uncertainty == 0.99
    starts = read_csv(tmp_path / "provenance.csv")
    assert (
        starts[0]["changed"] == ""
        and "collector.total_frames=1024 (was 512)" in starts[1]["changed"]
    )


def corrupt_checkpoint(run_dir: Path) -> None:
    (run_dir / "checkpoint.pt").write_bytes(b"\x00not a checkpoint")


REFUSALS = {  # overrides of the second start, what the directory holds, the one line
    "another U": (["resume=true", "ue.uncertainty=0.9"], None, "ue.uncertainty=0.9 is invalid: 0.96, as the run in"),
    "a bad value": (["resume=true", "optim.lr=-1"], None, "optim.lr=-1 is invalid"),
    "resume=false": ([], None, "already holds a run; pass resume=true"),
    "a held lock": (["resume=true"], "lock", "is in use by another training process"),
    "a corrupt checkpoint": (["resume=true"], corrupt_checkpoint, "unreadable"),
    "an incompatible checkpoint": (["resume=true", "policy.hidden=[32]"], None, "written with policy.hidden=[16]"),
}  # fmt: skip


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """One short recipe run; each refusal case starts from a copy of it."""
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    run_recipe_here(run_dir, *SHORT)
    return run_dir


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_a_refused_start_of_the_recipe_changes_no_byte_of_the_run(tmp_path, case, finished_run):
    overrides, prepare, message = REFUSALS[case]
    tmp_path.rmdir()
    shutil.copytree(finished_run, tmp_path)
    lock = RunLock(tmp_path).acquire() if prepare == "lock" else None
    if callable(prepare):
        prepare(tmp_path)
    before = digest(tmp_path)
    try:
        done = run_recipe_here(tmp_path, *SHORT, *overrides, check=False)
    finally:
        if lock is not None:
            lock.release()
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert message in line
    assert digest(tmp_path) == before


def test_a_refused_config_leaves_no_directory_behind(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from recipes import ppo_ue

    done = run_main_here(ppo_ue.main, ["ppo_ue.py", "experiment=smoke", "ue.uncertainty=2"])
    assert done.returncode == 2 and "ue.uncertainty=2 is invalid" in done.stderr
    assert list(tmp_path.iterdir()) == []  # no outputs/<env>/ either


def refuses_each_leaving_every_byte(start, run: Path, refusals) -> None:
    """``start(run, *overrides)`` of any app, for each ``(overrides, message)``: exit 2, one
    stderr line holding ``message``, and every byte of the run as it was."""
    before = digest(run)
    for overrides, message in refusals:
        done = start(run, *overrides)
        assert done.returncode == 2, overrides
        (line,) = done.stderr.strip().splitlines()
        assert message in line
        assert digest(run) == before


def refuses_a_second_writer_and_a_corrupt_checkpoint(start, run: Path, checkpoint: str) -> None:
    """``start(run, "resume=true")`` of any app: refused in one line with no byte changed while
    another process holds the run's lock, and with its checkpoint corrupted (then restored)."""
    with RunLock(run):
        held = digest(run)
        done = start(run, "resume=true")
        assert done.returncode == 2 and "in use by another training process" in done.stderr
        assert digest(run) == held
    good = (run / checkpoint).read_bytes()
    (run / checkpoint).write_bytes(b"\x00not a checkpoint")
    corrupt = digest(run)
    done = start(run, "resume=true")
    assert done.returncode == 2 and "unreadable" in done.stderr and digest(run) == corrupt
    (run / checkpoint).write_bytes(good)


TRAINER = ROOT / "recipes" / "ppo_ue_trainer.py"
TRAINER_TINY = ("env.name=Hopper-v5", "env.num_envs=2", "frames_per_batch=256",
                "minibatch_size=128", "trainer.optim_steps_per_batch=2", "trainer.num_epochs=1",
                "test.interval=256", "test.episodes=2", "test.max_steps=20", "policy.hidden=[16]",
                "critic.hidden=[16]", "trainer.progress_bar=false")  # fmt: skip


def trainer_here(run_dir: Path, *overrides: str):
    from recipes import ppo_ue_trainer

    argv = [str(TRAINER), *TRAINER_TINY, f"hydra.run.dir={run_dir}", *overrides]
    return run_main_here(ppo_ue_trainer.main, argv)


def test_the_trainer_app_refuses_without_a_trace_and_resumes_as_configured(tmp_path):
    run = tmp_path / "run"
    done = trainer_here(run, "trainer.total_frames=512", "trainer.uncertainty=0.9")
    assert done.returncode == 0, done.stderr[-3000:]
    assert not (run / ".hydra").exists() and (run / "config.yaml").is_file()
    refusals = [
        ([], "already holds a run; pass resume=true"),
        (["frames_per_batch=0"], "frames_per_batch=0 is invalid"),
        (["resume=true", "trainer.uncertainty=1.0"], "trainer.uncertainty=1.0 is invalid: 0.9"),
    ]
    refuses_each_leaving_every_byte(trainer_here, run, refusals)
    refuses_a_second_writer_and_a_corrupt_checkpoint(trainer_here, run, "trainer.pt")
    # the resume: its own U, the frames go on from the checkpoint
    done = trainer_here(run, "resume=true", "trainer.total_frames=768")
    assert done.returncode == 0, done.stderr[-3000:]
    assert OmegaConf.load(run / "config.yaml").trainer.uncertainty == 0.9
    assert [int(r["frames"]) for r in read_csv(run / "test.csv")] == [256, 512, 768]
    assert len(read_csv(run / "provenance.csv")) == 2


def test_the_loops_records_are_one_piece_of_code():
    import torch

    from recipes.runs import records

    assert records.next_due(512, 1024, 512) == 1536 and records.next_due(2048, 1024, 512) == 2048
    fresh = records.Progress(None, 600, 200, 300)
    assert (fresh.frames, fresh.iteration, fresh.next_eval, fresh.next_ckpt) == (0, 0, 200, 300)
    fresh.advance(256)
    assert fresh.evaluation_due() and fresh.next_eval == 400 and not fresh.evaluation_due()
    assert not fresh.checkpoint_due()
    fresh.advance(256)  # 512: both due, then the last batch (finished) is due for both
    assert fresh.checkpoint_due() and fresh.next_ckpt == 600 and fresh.evaluation_due()
    fresh.advance(88)
    assert fresh.finished and fresh.evaluation_due() and fresh.checkpoint_due()
    state = {**fresh.state(), "wall_time": 7.5}
    resumed = records.Progress(state, 900, 200, 300)
    assert resumed.state() | {"wall_time": 0} == state | {"wall_time": 0}
    assert resumed.wall_time() >= 7.5 and not resumed.finished
    row = resumed.row(torch.tensor([]), None, {"loss": 1.0}, lr=0.1, fps=2.0, now=resumed.started,
                      collect=0.5)  # fmt: skip
    assert list(row)[:4] == ["iteration", "frames", "train_return", "train_episodes"]
    assert (
        row["iteration"] == 3
        and row["train_episodes"] == 0
        and row["train_return"] != row["train_return"]
    )
    assert row["time_collect"] == 0.5 and row["wall_time"] == 7.5 and list(row)[-1] == "wall_time"
    row = records.test_row(512, torch.tensor([1.0, 3.0]), 64.0)
    assert row == {"frames": 512, "test_return_mean": 2.0, "test_return_std": pytest.approx(2**0.5),
                   "test_episodes": 2, "horizon": 64}  # fmt: skip
    assert records.test_row(0, torch.tensor([1.0]), 8)["test_return_std"] == 0.0
    columns = records.gate_columns(None)
    assert list(columns) == list(records.GATE_COLUMNS) and all(v != v for v in columns.values())


def test_a_trainer_run_killed_with_sigkill_resumes_from_its_checkpoint(tmp_path):
    # TorchRL's trainer saves every 512 frames; killed (no handler, no cleanup) once it has,
    # the run resumes at its own U with one test row per 256 frames, none twice
    import sys

    from tests.recipe_helpers import kill_when

    run = tmp_path / "run"
    own = ("trainer.total_frames=2560", "trainer.uncertainty=0.9",
           "trainer.save_trainer_interval=512")  # fmt: skip
    cmd = [sys.executable, str(TRAINER), *TRAINER_TINY, f"hydra.run.dir={run}", *own]
    kill_when(cmd, lambda: (run / "trainer.pt").exists() and len(read_csv(run / "test.csv")) >= 3)
    done = trainer_here(run, "resume=true", "trainer.total_frames=2560")
    assert done.returncode == 0, done.stderr[-3000:]
    assert OmegaConf.load(run / "config.yaml").trainer.uncertainty == 0.9
    assert [int(r["frames"]) for r in read_csv(run / "test.csv")] == [256 * i for i in range(1, 11)]
    starts = read_csv(run / "provenance.csv")
    assert len(starts) == 2 and int(starts[1]["frames"]) > 0  # resumed, not restarted
