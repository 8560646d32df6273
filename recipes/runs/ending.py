"""How a training run ends, shared by the recipes: a one-line failure with an exit status, the
run directory held by one process, and a sweep job that records its failure and lets the
others run."""

from __future__ import annotations

import contextlib
import shlex
import sys
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path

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
    (but for this process's lock file), and the empty parents Hydra made for it below the
    working directory (``outputs/<env>/``)."""
    if run_dir.is_dir() and {p.name for p in run_dir.iterdir()} <= {LOCK_FILE}:
        (run_dir / LOCK_FILE).unlink(missing_ok=True)
        run_dir.rmdir()
        remove_empty_parents(run_dir)
    print(message, file=sys.stderr)
    raise RunFailed(status, str(message))


def remove_empty_parents(path: Path) -> None:
    """Removes the empty folders above ``path`` that lie below the working directory."""
    cwd = Path.cwd().resolve()
    parent = path.resolve().parent
    while parent != cwd and cwd in parent.parents:
        try:
            parent.rmdir()  # only an empty folder goes
        except OSError:
            return
        parent = parent.parent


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
    except RunFailed as err:
        if err.code == 2 and lock.created and (run_dir / LOCK_FILE).exists():
            (run_dir / LOCK_FILE).unlink()  # a refused start leaves the directory as it found it
        raise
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


def next_commands(
    run_dir: Path, *, logs: Path | None = None, plot: bool = True, video: bool = True
) -> str:
    """The last lines of a finished run, the same for every app: where it is and the commands
    that come next (``video``: the run's env renders headless; ``plot``: it has a
    ``metrics.csv``)."""
    where = shlex.quote(str(run_dir))
    output = (
        f"logger output: {logs}" if logs is not None else "metrics.csv, test.csv, checkpoint.pt"
    )
    lines = [
        f"run finished: {run_dir} ({output})",
        f"  evaluate: python recipes/evaluate.py {where} [--episodes N] [--horizon H] [--seed S]",
    ]
    if video:
        lines.append(
            f"  watch:    python recipes/evaluate.py {where} --video {where}/policy.mp4 --no-eval"
        )
    lines.append(
        f"  export:   python recipes/evaluate.py {where} --export {where}/policy.pt2 --no-eval"
    )
    if plot:
        lines.append(f"  plot:     python recipes/analysis/plot_run.py {where}")
    return "\n".join(lines)
