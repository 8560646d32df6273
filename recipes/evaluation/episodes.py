"""Test episodes over several processes: the same episodes as in one process, sooner.

One evaluation of the paper's setting is 100 episodes of up to 2,048 steps side by side: up
to ~200k env steps. :class:`Evaluator` splits the episodes into contiguous blocks, runs the
first in the trainer and the others in worker processes kept for the whole run, and seeds
block ``[a, b)`` with ``seed + a``, so sub-env ``i`` always starts from ``seed + i``: the
returns are those of one process evaluating all episodes. Every block runs a CPU copy of the
actor (the trainer's may live on a GPU), loaded with the trainer's weights at each call.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor

import torch
from omegaconf import DictConfig, OmegaConf

from recipes.builders.factories import make_env, make_models
from recipes.evaluation.rollout import first_episodes

_WORKER_ACTOR = None  # the worker process's copy of the actor, built by its warm-up


def episode_blocks(episodes: int, workers: int) -> list[tuple[int, int]]:
    """``workers`` contiguous, near-equal ``[start, stop)`` blocks of ``range(episodes)``."""
    workers = max(1, min(workers, episodes))
    bounds = [episodes * i // workers for i in range(workers + 1)]
    return list(zip(bounds[:-1], bounds[1:]))


def run_block(
    env_name: str, actor, start: int, stop: int, horizon: int, seed: int, *, on_step=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(returns, lengths)`` of test episodes ``[start, stop)`` side by side, sub-env ``i``
    seeded ``seed + start + i`` (``on_step``: as for :func:`recipes.evaluation.rollout.first_episodes`)."""
    env = make_env(env_name, stop - start, horizon, seed=seed + start)
    try:
        return first_episodes(env, actor, horizon, on_step=on_step)
    finally:
        env.close()


def _exit_with_parent(parent: int) -> None:
    """A worker's initializer: a daemon thread ends the worker once the trainer is gone (a
    SIGKILLed trainer would otherwise leave it waiting for work forever)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _worker_actor(config: dict):
    """The worker process's actor, built once (the first call also pays for the imports)."""
    global _WORKER_ACTOR
    torch.set_num_threads(1)
    cfg = OmegaConf.create(config)
    if _WORKER_ACTOR is None:
        _WORKER_ACTOR = make_models(cfg, critic=False)[0]
    return cfg, _WORKER_ACTOR


def _worker_block(config: dict, actor_state: dict, start: int, stop: int, horizon: int, seed: int):
    cfg, actor = _worker_actor(config)
    actor.load_state_dict(actor_state)
    return run_block(cfg.env.name, actor, start, stop, horizon, seed)[0]


def _warm_up(config: dict) -> None:
    _worker_actor(config)


class Evaluator:
    """``cfg.eval.episodes`` deterministic test episodes over ``cfg.eval.workers`` processes.

    Args:
        cfg: the recipe's config (env, policy and eval groups are read).
        seed: sub-env ``i`` is seeded ``seed + i``, at every evaluation.

    Call it with the trained actor (on any device) and the horizon; :meth:`close` ends the
    workers.
    """

    def __init__(self, cfg: DictConfig, seed: int) -> None:
        self.cfg, self.seed = cfg, int(seed)
        self.blocks = episode_blocks(int(cfg.eval.episodes), int(cfg.eval.workers))
        self._pool: ProcessPoolExecutor | None = None
        self._config = OmegaConf.to_container(cfg, resolve=True)
        self._actor = make_models(cfg, critic=False)[0]  # the trainer's block's CPU copy
        # the workers start now: their start-up (a few seconds of imports) then overlaps the
        # first iterations instead of delaying the first evaluation
        self._workers()

    def _workers(self) -> ProcessPoolExecutor | None:
        if self._pool is None and len(self.blocks) > 1:
            self._pool = ProcessPoolExecutor(
                len(self.blocks) - 1,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_exit_with_parent,
                initargs=(os.getpid(),),
            )
            for _ in self.blocks[1:]:
                self._pool.submit(_warm_up, self._config)
        return self._pool

    def __call__(self, actor, horizon: int) -> torch.Tensor:
        """One return per episode, in sub-env order."""
        (first, *others) = self.blocks
        state = {k: v.detach().to("cpu", copy=True) for k, v in actor.state_dict().items()}
        self._actor.load_state_dict(state)
        futures: list[Future] = []
        if others:
            futures = [
                self._workers().submit(_worker_block, self._config, state, a, b, horizon, self.seed)
                for a, b in others
            ]
        # one intra-op thread, as in collection: per-step forwards are small, and a second
        # (spinning) OpenMP thread here would take the core a worker runs on
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            returns = [run_block(self.cfg.env.name, self._actor, *first, horizon, self.seed)[0]]
            returns += [f.result() for f in futures]
        finally:
            torch.set_num_threads(threads)
        return torch.cat(returns)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
