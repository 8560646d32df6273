"""Deterministic test episodes on VMAS: the multi-agent recipe's evaluation and
``recipes/evaluate.py``'s on a multi-agent run (no gymnasium)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from omegaconf import DictConfig

from recipes.builders.vmas_factories import NEXT_EPISODE_REWARD, make_env
from recipes.evaluation.rollout import first_episodes
from recipes.runs.files import rng_state, set_rng_state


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
    over agents of their summed rewards where it first ends (``horizon`` at the latest), by
    :func:`recipes.evaluation.rollout.first_episodes` (``on_step``: as there). The global
    generators are left as they were (VMAS seeds torch's, numpy's and Python's)."""
    saved = rng_state()
    env = make_env(env_cfg, stop - start, seed + start)
    try:
        return first_episodes(env, actor, horizon, reward_key=NEXT_EPISODE_REWARD, on_step=on_step)
    finally:
        env.close()
        set_rng_state(saved)


class TestEpisodes:
    """``episodes`` deterministic episodes of ``max_steps`` on VMAS envs seeded with ``seed``
    (the same episodes at every call): :func:`run_vmas_block` over all of them."""

    __test__ = False  # not a pytest class

    def __init__(self, env_cfg: DictConfig, episodes: int, seed: int) -> None:
        self.env_cfg, self.episodes, self.seed = env_cfg, int(episodes), int(seed)

    def __call__(self, actor) -> torch.Tensor:
        horizon = int(self.env_cfg.max_steps)
        return run_vmas_block(self.env_cfg, actor, 0, self.episodes, horizon, self.seed)[0]
