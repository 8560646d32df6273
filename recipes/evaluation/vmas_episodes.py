"""Deterministic test episodes on VMAS: the multi-agent recipe's evaluation and
``recipes/evaluate.py``'s on a multi-agent run (no gymnasium)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from omegaconf import DictConfig
from torchrl.envs.utils import ExplorationType, set_exploration_type

from recipes.builders.vmas_factories import NEXT_EPISODE_REWARD, make_env
from recipes.runs.files import rng_state, set_rng_state


@torch.no_grad()
def run_vmas_block(
    env_cfg: DictConfig,
    actor,
    start: int,
    stop: int,
    horizon: int,
    seed: int,
    *,
    on_step: Callable[[torch.Tensor], None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(returns, lengths)`` of test episodes ``[start, stop)``: one VMAS env each, side by side,
    the block's envs seeded together with ``seed + start``, each episode's return the mean
    over agents of their summed rewards where it first ends (``horizon`` at the latest). The
    global generators are left as they were (VMAS seeds torch's, numpy's and Python's).
    ``on_step`` gets, after every step, the mask of the envs still in their first episode."""
    saved = rng_state()
    env = make_env(env_cfg, stop - start, seed + start)
    finished = torch.zeros(stop - start, dtype=torch.bool)

    def progress(_env, td) -> None:
        finished.logical_or_(td["next", "done"].reshape(-1))
        if on_step is not None:
            on_step(~finished)

    try:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(int(horizon), actor, break_when_any_done=False, callback=progress)
    finally:
        env.close()
        set_rng_state(saved)
    done = rollout["next", "done"].squeeze(-1)
    ends = torch.where(done.any(dim=1), done.int().argmax(dim=1), done.shape[1] - 1)
    returns = rollout[NEXT_EPISODE_REWARD][torch.arange(stop - start), ends]
    return returns.mean(dim=(-2, -1)), ends + 1


class TestEpisodes:
    """``episodes`` deterministic episodes of ``max_steps`` on VMAS envs seeded with ``seed``
    (the same episodes at every call): :func:`run_vmas_block` over all of them."""

    __test__ = False  # not a pytest class

    def __init__(self, env_cfg: DictConfig, episodes: int, seed: int) -> None:
        self.env_cfg, self.episodes, self.seed = env_cfg, int(episodes), int(seed)

    def __call__(self, actor) -> torch.Tensor:
        horizon = int(self.env_cfg.max_steps)
        return run_vmas_block(self.env_cfg, actor, 0, self.episodes, horizon, self.seed)[0]
