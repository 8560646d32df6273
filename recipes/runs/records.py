"""What every training loop keeps and writes about itself, the same for each app: where the run
is (:class:`Progress`: the counters a resume continues from, when the next evaluation or
checkpoint is due), a row of ``metrics.csv`` with the gate's columns, a row of ``test.csv``,
and the checkpoint's common part."""

from __future__ import annotations

import math
import time
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from recipes.runs.files import rng_state

# the scheduler's statistics of each batch, as metrics.csv columns (docs/algorithm.md, rule 5)
GATE_COLUMNS = ("uncertainty", "tau", "next_tau", "posterior_uncertainty", "explore_fraction",
                "ratio_median", "ratio_q90")  # fmt: skip


class Progress:
    """Where a run is: its frames, iterations and wall time, and the frames at which the next
    evaluation and checkpoint are due; from zero or from a checkpoint's ``state``.

    Args:
        state: the checkpoint's state (None: a fresh run).
        total: the run's frame budget.
        eval_interval: frames between evaluations.
        checkpoint_interval: frames between checkpoints.
    """

    def __init__(
        self, state: dict | None, total: int, eval_interval: int, checkpoint_interval: int
    ) -> None:
        self.total = int(total)
        self.eval_interval, self.checkpoint_interval = int(eval_interval), int(checkpoint_interval)
        if state is None:
            self.frames, self.iteration, self.wall_before = 0, 0, 0.0
            self.next_eval, self.next_ckpt = self.eval_interval, self.checkpoint_interval
        else:
            self.frames, self.iteration = int(state["frames"]), int(state["iteration"])
            self.wall_before = float(state["wall_time"])
            self.next_eval, self.next_ckpt = int(state["next_eval"]), int(state["next_ckpt"])
        self.started = time.perf_counter()

    def start_clock(self) -> None:
        """Counts the run's wall time from now (the training loop's start, ``started``)."""
        self.started = time.perf_counter()

    def wall_time(self, now: float | None = None) -> float:
        """Seconds this run has trained, its earlier starts included."""
        return self.wall_before + (time.perf_counter() if now is None else now) - self.started

    def advance(self, frames: int) -> None:
        """One more iteration of ``frames`` frames."""
        self.iteration += 1
        self.frames += int(frames)

    @property
    def finished(self) -> bool:
        return self.frames >= self.total

    def evaluation_due(self) -> bool:
        """Whether to evaluate now (every ``eval_interval`` frames and at the end); moves the
        next evaluation on when it is."""
        if self.frames < self.next_eval and not self.finished:
            return False
        self.next_eval = next_due(self.next_eval, self.frames, self.eval_interval)
        return True

    def checkpoint_due(self) -> bool:
        """Whether to checkpoint now (every ``checkpoint_interval`` frames and at the end);
        moves the next checkpoint on when it is."""
        if self.frames < self.next_ckpt and not self.finished:
            return False
        self.next_ckpt = next_due(self.next_ckpt, self.frames, self.checkpoint_interval)
        return True

    def state(self) -> dict[str, Any]:
        """The counters a checkpoint holds (and :class:`Progress` resumes from)."""
        return {"frames": self.frames, "iteration": self.iteration, "wall_time": self.wall_time(),
                "next_eval": self.next_eval, "next_ckpt": self.next_ckpt}  # fmt: skip

    def row(self, returns: torch.Tensor, stats: dict[str, Any] | None, terms: dict[str, float],
            lr: float, fps: float, now: float, **times: float) -> dict[str, Any]:  # fmt: skip
        """The iteration's row of ``metrics.csv``: the training episodes that ended in the batch
        (``returns``), the gate's ``stats``, the loss ``terms``, the learning rate, the frames
        per second, the ``time_*`` seconds of each phase and the wall time at ``now``."""
        return {
            "iteration": self.iteration,
            "frames": self.frames,
            "train_return": returns.mean().item() if returns.numel() else math.nan,
            "train_episodes": returns.numel(),
            **gate_columns(stats),
            **terms,
            "lr": lr,
            "fps": fps,
            **{f"time_{phase}": seconds for phase, seconds in times.items()},
            "wall_time": self.wall_time(now),
        }


def gate_columns(stats: dict[str, Any] | None) -> dict[str, Any]:
    """The scheduler's statistics of the batch (nan for a run without the gate)."""
    stats = stats or {}
    return {key: stats.get(key, math.nan) for key in GATE_COLUMNS}


def test_row(frames: int, returns: torch.Tensor, horizon: int) -> dict[str, Any]:
    """A row of ``test.csv``: the test episodes' mean and spread at ``frames``."""
    return {
        "frames": frames,
        "test_return_mean": returns.mean().item(),
        "test_return_std": returns.std().item() if returns.numel() > 1 else 0.0,
        "test_episodes": returns.numel(),
        "horizon": int(horizon),
    }


def next_due(due: int, frames: int, interval: int) -> int:
    """The next multiple of ``interval`` steps after ``frames``, from ``due`` on."""
    while due <= frames:
        due += int(interval)
    return due


def checkpoint_state(cfg: DictConfig, progress: Progress, **modules: Any) -> dict[str, Any]:
    """The app's ``modules`` (state dicts) with what every checkpoint holds besides: the
    counters of ``progress``, the RNG states and the resolved config the run continues with."""
    return {**progress.state(), **modules, "rng": rng_state(),
            "config": OmegaConf.to_container(cfg, resolve=True)}  # fmt: skip
