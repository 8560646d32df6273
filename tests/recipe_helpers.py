"""Running recipes/ppo_ue.py from the tests: as a subprocess, or in-process (fast)."""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ppo_ue.py"
# metrics.csv's columns that time the run: the only ones two runs of one config may differ in
TIME_COLUMNS = frozenset(
    {"fps", "wall_time", "time_collect", "time_update", "time_advantage", "time_sync"}
)


def recipe_command(run_dir: Path, *overrides: str, experiment: str = "smoke") -> list[str]:
    return [
        sys.executable, str(RECIPE), f"experiment={experiment}", f"hydra.run.dir={run_dir}",
        *overrides,
    ]  # fmt: skip


def run_recipe(run_dir: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        recipe_command(run_dir, *overrides), cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"recipe failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def run_sweep(sweep_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    """``recipes/ppo_ue.py -m`` into ``sweep_dir`` as a process of its own (its launcher's
    jobs: for Hydra's basic launcher, in turn in that process); fails unless it exits 0."""
    cmd = [sys.executable, str(RECIPE), "-m", f"hydra.sweep.dir={sweep_dir}", *overrides]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def process_tree(root: int) -> dict[int, bytes]:
    """The processes below ``root`` (children, their children, ...) with their command lines."""
    parents, cmdlines = {}, {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parents[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    cmdlines[int(entry)] = f.read().replace(b"\0", b" ")
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = set(), [root]
    while frontier:
        pid = frontier.pop()
        children = {c for c, p in parents.items() if p == pid} - found
        found |= children
        frontier.extend(children)
    return {pid: cmdlines.get(pid, b"") for pid in found}


def load_recipe_module():
    """The recipe as a module, so its Hydra app can run in-process."""
    spec = importlib.util.spec_from_file_location("ppo_ue_recipe", RECIPE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_in_process(
    recipe, run_dir: Path, *overrides: str, experiment: str = "smoke"
) -> tuple[int, str]:
    """Runs the recipe's Hydra app in this process; returns (exit status, stderr)."""
    done = _run_here(recipe, run_dir, *overrides, experiment=experiment)
    return done.returncode, done.stderr


def _run_here(recipe, run_dir: Path, *overrides: str, experiment: str = "smoke"):
    argv = recipe_command(run_dir, *overrides, experiment=experiment)[1:]
    return run_main_here(recipe.main, argv)


def run_main_here(main, argv: list[str]) -> subprocess.CompletedProcess:
    """A Hydra app's ``main()`` in this process with ``sys.argv = argv``: its exit status and
    what it printed."""
    saved, sys.argv = sys.argv, argv
    stdout, stderr = io.StringIO(), io.StringIO()
    code = 0
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            main()
    except SystemExit as exit_info:
        code = exit_info.code if isinstance(exit_info.code, int) else 1
    finally:
        sys.argv = saved
    return subprocess.CompletedProcess(argv, code, stdout.getvalue(), stderr.getvalue())


_RECIPE = []  # this process's recipe module, loaded on first use


def run_recipe_here(run_dir: Path, *overrides: str, check: bool = True):
    """:func:`run_recipe` in this process (no interpreter start-up): for runs that need no
    process of their own (no kill, no compile); collector workers fork from the tests'
    forkserver (``tests/conftest.py``)."""
    if not _RECIPE:
        _RECIPE.append(load_recipe_module())
    done = _run_here(_RECIPE[0], run_dir, *overrides)
    if check and done.returncode != 0:
        raise AssertionError(f"recipe failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return done


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="session")
def recipe_module():
    return load_recipe_module()


def kill_when(cmd: list[str], ready, timeout: float = 240.0) -> None:
    """Runs ``cmd`` and kills it with SIGKILL (no handler, no cleanup) as soon as ``ready()``
    holds; fails if the process ended first."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None and not ready():
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
