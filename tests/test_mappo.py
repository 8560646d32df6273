"""recipes/mappo_ue.py: PPO-UE in TorchRL's MAPPO / IPPO on VMAS navigation, at tiny sizes."""

from __future__ import annotations

import importlib.util
import json
import math
import re
import shlex
import subprocess
from pathlib import Path

import pytest
import torch

from tests.recipe_helpers import ROOT, TIME_COLUMNS, read_csv, run_main_here

pytestmark = [
    pytest.mark.skipif(
        importlib.util.find_spec("vmas") is None, reason="needs the multiagent extra"
    ),
    pytest.mark.xdist_group("mappo"),  # one worker: its runs are made once
]

MAPPO = ROOT / "recipes" / "mappo_ue.py"
# 6 envs x 100 steps per batch, 3 batches; a test every 1,200 frames, a checkpoint every batch
TINY = ("collector.frames_per_batch=600", "collector.total_frames=1800", "optim.epochs=2",
        "optim.minibatch_size=200", "eval.episodes=2", "eval.interval=1200",
        "checkpoint.interval=600", "model.hidden=[16]", "threads=1")  # fmt: skip
UE_COLUMNS = {"uncertainty", "tau", "next_tau", "posterior_uncertainty", "explore_fraction",
              "ratio_median", "ratio_q90"}  # fmt: skip


def mappo_here(run_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    """The recipe's Hydra app in this process: exit status, stdout, stderr."""
    from recipes import mappo_ue

    return run_main_here(mappo_ue.main, [str(MAPPO), f"hydra.run.dir={run_dir}", *TINY, *overrides])


def trained(run_dir: Path, *overrides: str) -> Path:
    done = mappo_here(run_dir, *overrides)
    assert done.returncode == 0, done.stderr[-3000:]
    return run_dir


@pytest.fixture(scope="module")
def mappo_run(tmp_path_factory) -> Path:
    return trained(tmp_path_factory.mktemp("mappo") / "run")


def test_mappo_ue_trains_with_pu_and_tau_in_its_csv(mappo_run):
    metrics = read_csv(mappo_run / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2, 3]
    assert [int(r["frames"]) for r in metrics] == [600, 1200, 1800]
    for earlier, later in zip(metrics, metrics[1:]):  # tau_{k+1}, ranked from batch k, gates k+1
        assert later["tau"] == earlier["next_tau"]
    assert float(metrics[0]["tau"]) == 0.0  # rule 6: the first batch explores everywhere
    assert float(metrics[-1]["tau"]) > 0.0  # from batch 3 on the gate engages
    for row in metrics:
        assert 0.0 <= float(row["posterior_uncertainty"]) <= 1.0
        assert float(row["uncertainty"]) == 0.96 and int(row["train_episodes"]) == 6
        assert math.isfinite(float(row["train_return"])) and float(row["loss_critic"]) > 0
    tests = read_csv(mappo_run / "test.csv")
    assert [(int(r["frames"]), int(r["test_episodes"]), int(r["horizon"])) for r in tests] == [
        (1200, 2, 100),
        (1800, 2, 100),
    ]
    state = torch.load(mappo_run / "checkpoint.pt", weights_only=False)
    assert state["frames"] == 1800 and int(state["scheduler"]["k"]) == 3
    assert float(state["policy"]["tau"]) == pytest.approx(float(metrics[-1]["next_tau"]), rel=1e-5)


def test_u1_is_plain_mappo_bit_for_bit(mappo_run, tmp_path):
    """U = 1 through the gate and the scheduler equals the recipe with neither."""
    gated = trained(tmp_path / "u1", "ue.uncertainty=1.0")
    plain = trained(tmp_path / "plain", "ue.gate=false")

    assert without_gate_columns(gated) == without_gate_columns(plain)
    assert read_csv(gated / "test.csv") == read_csv(plain / "test.csv")
    assert all(r["tau"] == "nan" for r in read_csv(plain / "metrics.csv"))
    assert without_gate_columns(gated) != without_gate_columns(mappo_run)  # U = 0.96 is not


def without_gate_columns(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIME_COLUMNS | UE_COLUMNS}
            for r in read_csv(run / "metrics.csv")]  # fmt: skip


def test_ippo_with_per_agent_parameters_trains_and_at_u1_is_plain_ippo(tmp_path):
    ippo = ("model.algorithm=ippo", "model.share_params=false")
    run = trained(tmp_path / "ippo", *ippo)
    metrics = read_csv(run / "metrics.csv")
    assert [int(r["frames"]) for r in metrics] == [600, 1200, 1800]
    assert float(metrics[-1]["tau"]) > 0.0  # from batch 3 on the gate engages
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    # per-agent parameters: the MultiAgentMLP keeps one set per agent (3 agents)
    weights = [v for k, v in state["policy"].items() if k.endswith("weight") and v.dim() == 3]
    assert weights and all(w.shape[0] == 3 for w in weights)
    # U = 1 through the gate and the scheduler is IPPO without them, bit for bit (2 batches:
    # at U = 1 every batch is gated by tau = 0, the second as the first)
    short = (*ippo, "collector.total_frames=1200", "eval.interval=600")
    gated = trained(tmp_path / "u1", *short, "ue.uncertainty=1.0")
    plain = trained(tmp_path / "plain", *short, "ue.gate=false")
    assert without_gate_columns(gated) == without_gate_columns(plain)
    assert read_csv(gated / "test.csv") == read_csv(plain / "test.csv")


def test_a_run_resumes_from_its_checkpoint_with_contiguous_iterations(mappo_run, tmp_path):
    run = trained(tmp_path / "run", "collector.total_frames=1200")
    first = read_csv(run / "metrics.csv")
    done = mappo_here(run, "resume=true")
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = read_csv(run / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2, 3]
    assert metrics[:2] == first  # the rows up to the checkpoint are kept as they were
    assert metrics[2]["tau"] == first[-1]["next_tau"]  # the gate state came back
    assert [int(r["frames"]) for r in read_csv(run / "provenance.csv")] == [0, 1200]
    # the first 2 iterations equal the uninterrupted run's (the resumed env restarts episodes)
    uninterrupted = read_csv(mappo_run / "metrics.csv")
    drop = TIME_COLUMNS
    assert [{k: v for k, v in r.items() if k not in drop} for r in metrics[:2]] == [
        {k: v for k, v in r.items() if k not in drop} for r in uninterrupted[:2]
    ]
    again = mappo_here(run, "resume=auto")
    assert again.returncode == 0 and "already complete" in again.stdout
    (run / "checkpoint.pt").unlink()  # as in a fresh clone of results/: CSVs, no checkpoint
    again = mappo_here(run, "resume=auto")
    assert again.returncode == 0 and "already complete (by its CSVs)" in again.stdout
    assert read_csv(run / "metrics.csv") == metrics


def test_a_resume_keeps_the_runs_u_and_a_refused_start_changes_nothing(tmp_path):
    from tests.test_lifecycle import (
        refuses_a_second_writer_and_a_corrupt_checkpoint,
        refuses_each_leaving_every_byte,
    )

    run = trained(tmp_path / "run", "ue.uncertainty=0.99", "collector.total_frames=1200")
    refuses_each_leaving_every_byte(mappo_here, run, [
        (["resume=true", "ue.uncertainty=0.9"], "ue.uncertainty=0.9 is invalid: 0.99, as the run"),
        (["resume=true", "optim.lr=-1"], "optim.lr=-1 is invalid"),
        ([], "already holds a run; pass resume=true"),
    ])  # fmt: skip
    refuses_a_second_writer_and_a_corrupt_checkpoint(mappo_here, run, "checkpoint.pt")
    done = mappo_here(run, "resume=true")  # TINY's 1,800 frames: the budget may grow
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = read_csv(run / "metrics.csv")
    assert [r["uncertainty"] for r in metrics] == ["0.99"] * 3


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("env.name=nowhere", "env.name='nowhere' is invalid: one of balance,"),
        ("collector.frames_per_batch=650", "a multiple of env.max_steps (100)"),
        ("model.algorithm=qmix", "model.algorithm='qmix' is invalid: one of mappo, ippo"),
        ("ue.uncertainty=1.5", "ue.uncertainty=1.5 is invalid: a number in [0, 1]"),
    ],
)
def test_a_bad_value_is_one_line_exit_2_and_nothing_written(tmp_path, override, message):
    run = tmp_path / "run"
    done = mappo_here(run, override)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert not run.exists()


def test_the_run_ends_with_the_shared_lines_and_each_command_works(tmp_path, capsys):
    """The end lines every app prints; each command in them runs on the run: the evaluation
    repeats the run's final one, the export is the multi-agent actor, the plot is written."""
    from recipes import evaluate
    from recipes.analysis import plot_run

    run = tmp_path / "run"
    done = mappo_here(run, "collector.total_frames=600", "eval.interval=600")
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.strip().splitlines()
    first = lines.index(f"run finished: {run} (metrics.csv, test.csv, checkpoint.pt)")
    commands = [line.split(":", 1)[1].strip() for line in lines[first + 1 :]]
    scripts = [shlex.split(c)[1] for c in commands]
    assert scripts == ["recipes/evaluate.py", "recipes/evaluate.py", "recipes/analysis/plot_run.py"]
    for command, script in zip(commands, scripts):
        argv = shlex.split(re.sub(r"\[[^]]*\]", "", command))[2:]
        if script == "recipes/evaluate.py":
            assert evaluate.main(argv) == 0, command
        else:
            plot_run.main(argv)
    (final,) = read_csv(run / "test.csv")
    (summary,) = [json.loads(p.read_text()) for p in (run / "eval").glob("*.json")]
    assert f"{summary['test_return_mean']:.6g}" == final["test_return_mean"]
    assert (run / "learning_curve.png").stat().st_size > 0
    program = torch.export.load(run / "policy.pt2").module()
    actions = program(torch.zeros(5, 3, 18))  # [N, agents, obs] -> [N, agents, act]
    assert actions.shape == (5, 3, 2) and actions.abs().max() <= 1
    capsys.readouterr()
    assert evaluate.main([str(run), "--video", str(run / "v.mp4")]) == 2  # not recorded
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "is a VMAS scenario, which renders through pyglet" in line
    assert not (run / "v.mp4").exists()


def test_a_run_killed_with_sigkill_resumes_as_it_was_configured(tmp_path):
    # killed (no handler, no cleanup) once a batch is logged and checkpointed, then resumed
    # without repeating its U: the rows are contiguous and every one at the run's own U
    import sys

    from tests.recipe_helpers import kill_when

    run = tmp_path / "run"
    cmd = [sys.executable, str(MAPPO), f"hydra.run.dir={run}", *TINY, "ue.uncertainty=0.99",
           "collector.total_frames=6000"]  # fmt: skip
    kill_when(
        cmd, lambda: (run / "checkpoint.pt").exists() and len(read_csv(run / "metrics.csv")) >= 2
    )
    done = mappo_here(run, "resume=true", "collector.total_frames=6000")
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = read_csv(run / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == list(range(1, 11))
    assert [int(r["frames"]) for r in metrics] == [600 * i for i in range(1, 11)]
    assert {r["uncertainty"] for r in metrics} == {"0.99"}
    starts = read_csv(run / "provenance.csv")
    assert len(starts) == 2 and int(starts[1]["frames"]) > 0  # resumed, not restarted
