"""What every training loop writes about itself, the same for each app: the counters a resume
continues from, the gate's columns of ``metrics.csv``, a row of ``test.csv``, when the next
evaluation or checkpoint is due, and the checkpoint's common part."""

from __future__ import annotations

import math
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from recipes.runs.files import rng_state

# the scheduler's statistics of each batch, as metrics.csv columns (docs/algorithm.md, rule 5)
GATE_COLUMNS = ("uncertainty", "tau", "next_tau", "posterior_uncertainty", "explore_fraction",
                "ratio_median", "ratio_q90")  # fmt: skip


def counters(state: dict | None, eval_interval: int, checkpoint_interval: int) -> tuple:
    """``(frames, iteration, wall_time, next_eval, next_ckpt)`` a run starts from: zeros and the
    first intervals for a fresh run, the checkpoint's for a resumed one."""
    if state is None:
        return 0, 0, 0.0, int(eval_interval), int(checkpoint_interval)
    return (state["frames"], state["iteration"], state["wall_time"], state["next_eval"],
            state["next_ckpt"])  # fmt: skip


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


def checkpoint_state(cfg: DictConfig, **state: Any) -> dict[str, Any]:
    """``state`` (counters and the app's modules) with what every checkpoint holds besides:
    the RNG states and the resolved config the run continues with."""
    return {**state, "rng": rng_state(), "config": OmegaConf.to_container(cfg, resolve=True)}
