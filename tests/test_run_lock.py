"""One training process per run directory: the lock, the refusal, and no stale lock after a kill."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from recipes.runs.lock import LOCK_FILE, RunLock
from tests.recipe_helpers import (
    ROOT,
    read_csv,
    recipe_command,
    run_recipe_here,
    run_sweep,
)

LONG = ("collector.total_frames=1000000", "policy.annealing_frames=4096")


def files(run_dir: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(run_dir)): p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file()
    }


def wait_for_rows(run_dir: Path, rows: int, proc: subprocess.Popen, timeout: float = 90) -> None:
    deadline = time.monotonic() + timeout
    path = run_dir / "metrics.csv"
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and len(read_csv(path)) >= rows and (run_dir / "checkpoint.pt").exists():
            return
        time.sleep(0.2)
    raise AssertionError(f"the first run wrote no {rows} rows (exit {proc.poll()})")


def test_lock_is_exclusive_and_released():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        with RunLock(d):
            assert (Path(d) / LOCK_FILE).read_text().strip() == str(os.getpid())
            child = subprocess.run(  # another process sees the lock, and the holder's pid
                [
                    sys.executable,
                    "-c",
                    f"from recipes.runs.lock import RunLock; RunLock({d!r}).acquire()",
                ],
                capture_output=True,
                text=True,
            )
            assert child.returncode != 0 and f"(pid {os.getpid()})" in child.stderr
        RunLock(d).acquire().release()  # released: free again, the file left in place
        assert (Path(d) / LOCK_FILE).exists()


def test_second_start_is_refused_and_a_killed_run_resumes(tmp_path):
    first = subprocess.Popen(
        recipe_command(tmp_path, *LONG, "checkpoint.interval=512"),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: SIGSTOP and SIGKILL reach all of it
    )
    try:
        wait_for_rows(tmp_path, 3, first)
        os.killpg(first.pid, signal.SIGSTOP)  # alive and holding the lock, writing nothing
        before = files(tmp_path)
        for resume in ("false", "true", "auto"):
            # in this process: another process than the holder, as a second start would be
            second = run_recipe_here(tmp_path, *LONG, f"resume={resume}", check=False)
            lines = second.stderr.strip().splitlines()
            assert second.returncode == 2, second.stderr[-2000:]
            assert lines == [
                f"error: {tmp_path} is in use by another training process (pid {first.pid}); "
                "nothing was changed"
            ]
            assert files(tmp_path) == before  # not a byte changed
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    # the kernel dropped the lock with the process: the resume starts at once
    started = time.monotonic()
    run_recipe_here(
        tmp_path, "collector.total_frames=4096", "policy.annealing_frames=4096", "resume=true"
    )
    assert time.monotonic() - started < 120
    iterations = [int(r["iteration"]) for r in read_csv(tmp_path / "metrics.csv")]
    assert iterations == list(range(1, 17))


def test_sweep_skips_a_job_whose_directory_another_job_holds(tmp_path):
    # two jobs, one directory: the first to lock it trains, the other is reported skipped
    proc = run_sweep(tmp_path, "experiment=smoke", "resume=auto", "collector.total_frames=4096",
                     "policy.annealing_frames=4096", "seed=0,1", "hydra/launcher=joblib",
                     "hydra.launcher.n_jobs=2", "hydra.sweep.subdir=shared")  # fmt: skip
    run = tmp_path / "shared"
    assert proc.stderr.count(f"run {run} skipped: in use by another process") == 1
    assert "failed" not in proc.stderr and not (run / "FAILED").exists()
    assert [int(r["iteration"]) for r in read_csv(run / "metrics.csv")] == list(range(1, 17))
