"""What a run leaves on disk: CSV tables that survive resumption, and atomic checkpoints.

Checkpoints are this module's own (:func:`save_checkpoint`: one ``torch.save`` file, fsync,
one ``os.replace``, fsync of the directory) rather than ``torchrl.checkpoint.Checkpoint``.
TorchRL 0.14's ``Checkpoint.save`` re-saves over an existing checkpoint in two renames (the old
one aside, then the new one in), so a SIGKILL between them leaves no checkpoint at the path
(both copies survive only under hidden ``.stage-``/``.backup-`` names), and it never fsyncs;
the recipe's guarantee is that a kill at any moment leaves the previous checkpoint or the new
one at ``checkpoint.pt``.
"""

from __future__ import annotations

import csv
import datetime
import importlib.metadata
import os
import platform
import random
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch


class CSVTable:
    """An append-only CSV file, one row per call, flushed at once.

    On resumption, :meth:`truncate` drops the rows written after the last
    checkpoint, so that the table has no duplicated and no missing rows.
    The columns are fixed by the first row written (or by the existing header).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.fieldnames: list[str] | None = None
        if self.path.exists() and self.path.stat().st_size > 0:
            with self.path.open(newline="") as f:
                self.fieldnames = next(csv.reader(f), None)

    def write(self, row: dict[str, Any]) -> None:
        if self.fieldnames is not None and not self.path.exists():  # cleared by another handle
            self.fieldnames = None
        new = self.fieldnames is None
        if new:
            self.fieldnames = list(row)
        elif set(row) - set(self.fieldnames):  # a column the file did not have: widen it
            self._widen([k for k in row if k not in self.fieldnames])
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fieldnames, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(v) for k, v in row.items()})
            f.flush()
            os.fsync(f.fileno())

    def _widen(self, columns: list[str]) -> None:
        with self.path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        self.fieldnames = [*self.fieldnames, *columns]
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fieldnames, restval="")
            writer.writeheader()
            writer.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def clear(self) -> None:
        """Removes the file: a fresh run starts its table anew."""
        self.path.unlink(missing_ok=True)
        self.fieldnames = None

    def truncate(self, column: str, last: float) -> int:
        """Keeps only the rows whose ``column`` is at most ``last``; returns how many remain."""
        if self.fieldnames is None:
            return 0
        with self.path.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if _complete(r) and float(r[column]) <= last]
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fieldnames)
            writer.writeheader()
            writer.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        return len(rows)


def _complete(row: dict[str, str | None]) -> bool:
    """False for a row torn by a crash mid-write (missing or unparsable fields)."""
    return None not in row and all(v is not None and v != "" for v in row.values())


def _fmt(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def finished_by_tables(run_dir: Path, total_frames: int, horizons: Sequence[int]) -> bool:
    """True when the run's CSVs show it complete (its last iteration reached ``total_frames``
    and a final test row exists for every one of ``horizons``), as for a committed run whose
    checkpoint was not kept. A run stopped between its final evaluations is not complete."""
    try:
        with (run_dir / "metrics.csv").open(newline="") as f:
            frames = [int(r["frames"]) for r in csv.DictReader(f) if _complete(r)]
        with (run_dir / "test.csv").open(newline="") as f:
            tests = [r for r in csv.DictReader(f) if _complete(r)]
    except (OSError, KeyError, ValueError):
        return False
    end = max(frames, default=0)
    final = {int(r["horizon"]) for r in tests if int(r["frames"]) == end}
    return end >= total_frames and set(horizons) <= final


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name with its family and model numbers (from ``/proc/cpuinfo``, e.g.
    ``AMD EPYC (family 26, model 2)``: hosts sold under one name differ in speed by 2x); the
    platform's processor elsewhere."""
    try:
        fields: dict[str, str] = {}
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if not key.strip():
                break  # the first processor's block is enough
            fields.setdefault(key.strip(), value.strip())
        if "model name" in fields:
            labels = {"cpu family": "family", "model": "model"}
            numbers = [f"{label} {fields[key]}" for key, label in labels.items() if key in fields]
            return fields["model name"] + (f" ({', '.join(numbers)})" if numbers else "")
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _git(*args: str) -> str:
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=Path(__file__).resolve().parents[1],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


# What the training code is made of: changes elsewhere (results, docs) do not make a run dirty.
CODE = ("torchrl_ue", "recipes", "configs", "pyproject.toml")


def _checked_out() -> str:
    commit = _git("rev-parse", "--short", "HEAD") or "unknown"
    if commit != "unknown" and _git("status", "--porcelain", "--untracked-files=no", "--", *CODE):
        commit += "+dirty"
    return commit


# Taken when this module is imported, i.e. when the process loaded the recipe's code: a
# sweep's long-lived workers (joblib, submitit) keep running that code whatever HEAD is later.
LOADED_COMMIT = _checked_out()


def provenance(frames: int) -> dict[str, Any]:
    """What a (re)start of a run ran on: UTC time, frames so far, the git commit whose code
    this process loaded (``+dirty`` when tracked files differed from it), the checkout's
    commit at this start (``head``: later than ``commit`` in a sweep worker that outlived
    commits), the machine, and versions."""
    return {
        "started": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "frames": frames,
        "commit": LOADED_COMMIT,
        "head": _checked_out(),
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "cpu": cpu_model(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        **{name: _version(name) for name in ("torchrl", "gymnasium", "mujoco")},
    }


def _version(package: str) -> str:
    """An installed package's version, without importing it (the VMAS app never loads
    gymnasium)."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return ""


def rng_state() -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Writes ``state`` atomically: temporary file, fsync, rename.

    A crash at any moment leaves either the previous checkpoint or the new one,
    never a torn file.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read or does not fit the configured run."""


# Config keys a checkpoint must agree with: they fix the shapes of what it holds.
STRUCTURAL_KEYS = (
    "env.name",
    "env.num_envs",
    "env.normalize_obs",
    "collector.frames_per_batch",
    "collector.workers",
    "policy.hidden",
    "policy.activation",
    "policy.distribution",
    "policy.std",
    "critic.hidden",
    "critic.activation",
    "loss.name",
)


def check_compatible(
    saved: dict[str, Any], current: dict[str, Any], keys: Sequence[str] = STRUCTURAL_KEYS
) -> None:
    """Raises :class:`CheckpointError` naming the first of ``keys`` (by default the recipe's
    structural keys) that differs."""
    for key in keys:
        a, b = _lookup(saved, key), _lookup(current, key)
        if a != b:
            raise CheckpointError(
                f"the checkpoint was written with {key}={a!r}, this run has {key}={b!r}"
            )


def _lookup(tree: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        if not isinstance(tree, dict) or part not in tree:
            return None
        tree = tree[part]
    return tree


def read_checkpoint(path: str | Path) -> Any:
    """``torch.load`` of a checkpoint on the CPU; :class:`CheckpointError` (one line) when it
    is unreadable."""
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many kinds on a damaged file
        detail = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise CheckpointError(
            f"checkpoint {path} is unreadable ({type(err).__name__}: {detail})."
        ) from None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}: nothing to resume from.")
    state = read_checkpoint(path)
    if not isinstance(state, dict) or "frames" not in state:
        raise CheckpointError(f"checkpoint {path} is not a torchrl_ue recipe checkpoint.")
    return state
