"""How a training run ends, shared by the recipes: a one-line failure with an exit status, the
run directory held by one process, and a sweep job that records its failure and lets the
others run."""

from __future__ import annotations

import contextlib
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from omegaconf import OmegaConf

from recipes.checks.ppo_ue_config import ConfigError
from recipes.runs.files import (
    STRUCTURAL_KEYS,
    CheckpointError,
    check_compatible,
    finished_by_tables,
    load_checkpoint,
)
from recipes.runs.lock import LOCK_FILE, RunLock, RunLocked

FAILED = "FAILED"


class RunFailed(SystemExit):
    """The exit of a run stopped with a one-line message (config error, bad checkpoint, NaN)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(status)
        self.message = message


class RunInUse(RunFailed):
    """The exit of a start refused because another live process holds the run directory."""


def fail(message, run_dir: Path, status: int = 2) -> None:
    """One line on stderr and an exit status; removes the run dir if Hydra just made it empty
    (but for this process's lock file)."""
    if run_dir.is_dir() and {p.name for p in run_dir.iterdir()} <= {LOCK_FILE}:
        (run_dir / LOCK_FILE).unlink(missing_ok=True)
        run_dir.rmdir()
    print(message, file=sys.stderr)
    raise RunFailed(status, str(message))


@contextlib.contextmanager
def hold(run_dir: Path) -> Iterator[None]:
    """The run directory's lock for the block, or :class:`RunInUse` (one line on stderr)."""
    lock = RunLock(run_dir)
    try:
        lock.acquire()
    except RunLocked as err:
        print(err, file=sys.stderr)
        raise RunInUse(2, str(err)) from None
    try:
        yield
    finally:
        lock.release()


def sweep_job(train: Callable, cfg, run_dir: Path) -> None:
    """``train(cfg, run_dir)`` as one job of a sweep.

    One failed run must not stop the others: it leaves a FAILED marker, which
    recipes/analysis/report.py lists, and the launcher moves on. A run whose directory another
    live process holds is skipped: that process owns the directory, nothing is written there.
    An exit the run did not ask for is no failure and goes on up: Ctrl-C, or submitit's handler
    of Slurm's pre-emption / time-limit signal, which requeues the job and exits (the requeued
    job resumes from the checkpoint, resume=auto).
    """
    try:
        train(cfg, run_dir)
    except RunInUse:
        print(f"run {run_dir} skipped: in use by another process", file=sys.stderr)
    except BaseException as err:  # noqa: BLE001 - SystemExit from fail() included
        if isinstance(err, SystemExit) and err.code in (0, None):
            return
        if isinstance(err, KeyboardInterrupt) or (
            isinstance(err, SystemExit) and not isinstance(err, RunFailed)
        ):
            raise
        run_dir.mkdir(parents=True, exist_ok=True)
        detail = err.message if isinstance(err, RunFailed) else traceback.format_exc()
        (run_dir / FAILED).write_text(f"{detail}\n")
        print(f"run {run_dir} failed: {detail.strip().splitlines()[-1]}", file=sys.stderr)


def holds_checkpoint(resume, run_dir: Path, checkpoint: str) -> bool:
    """Whether ``run_dir`` holds ``checkpoint``; refuses (one line, exit 2) ``resume=false`` on a
    directory that holds one and ``resume=true`` on one that does not."""
    has_checkpoint = (run_dir / checkpoint).exists()
    if resume is False and has_checkpoint:
        fail(
            ConfigError("resume", False, f"{run_dir} already holds a run; pass resume=true"),
            run_dir,
        )
    if resume is True and not has_checkpoint:
        fail(
            ConfigError("resume", True, f"{run_dir} holds no {checkpoint} to resume from"), run_dir
        )
    return has_checkpoint


def resume_state(
    cfg,
    run_dir: Path,
    checkpoint: str,
    horizons: Sequence[int],
    keys: Sequence[str] = STRUCTURAL_KEYS,
) -> dict | None:
    """The checkpoint state a run continues from (None: a fresh start), read and vetted
    (``keys`` must agree with ``cfg``) before anything in ``run_dir`` changes. A run already
    complete, by its checkpoint or (``resume=auto`` without one) by its CSVs at every horizon
    of ``horizons``, exits with status 0 and a line saying so."""
    has_checkpoint = holds_checkpoint(cfg.resume, run_dir, checkpoint)
    total = cfg.collector.total_frames
    if cfg.resume == "auto" and not has_checkpoint and finished_by_tables(run_dir, total, horizons):
        print(f"{run_dir}: already complete (by its CSVs), nothing to do")
        raise SystemExit(0)
    if not (has_checkpoint and cfg.resume):
        return None
    try:
        state = load_checkpoint(run_dir / checkpoint)
        check_compatible(state.get("config", {}), OmegaConf.to_container(cfg, resolve=True), keys)
    except CheckpointError as err:
        fail(f"error: cannot resume from {run_dir / checkpoint}: {err}", run_dir)
    if state["frames"] >= total:
        print(f"{run_dir}: already complete ({state['frames']} frames), nothing to do")
        raise SystemExit(0)
    return state
