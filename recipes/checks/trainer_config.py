"""Validation of ``recipes/ppo_ue_trainer.py``'s config before anything is built.

The same one-line errors as the recipe's (:class:`recipes.checks.ppo_ue_config.ConfigError`: the key,
the value and what is allowed), for the keys of ``configs/ppo_ue_trainer.yaml``; the collector
class is checked here too, so an asynchronous one is refused before TorchRL starts a worker.
"""

from __future__ import annotations

from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import BaseCollector, MultiCollector

from recipes.checks.ppo_ue_config import env_name
from recipes.checks.toolkit import (
    ConfigError,
    check,
    is_int,
    is_number,
    positive_int,
    positive_number,
)
from torchrl_ue.trainers import check_synchronous

COLLECTOR_KEY = "trainer.collector._target_"


def validate_trainer(cfg: DictConfig) -> None:
    """Raises :class:`ConfigError` for the first value the trainer app cannot run with."""
    env_name(cfg)
    num_envs = positive_int(cfg, "env.num_envs")
    positive_int(cfg, "env.max_episode_steps")

    workers = _collector_workers(cfg)
    fpb = positive_int(cfg, "frames_per_batch")
    if fpb % (num_envs * workers):
        across = f"env.num_envs x trainer.collector.num_workers = {num_envs} x {workers}"
        raise ConfigError(
            "frames_per_batch", fpb, f"a multiple of {across if workers > 1 else num_envs}"
        )
    check(
        cfg,
        "minibatch_size",
        lambda v: is_int(v) and 1 <= v <= fpb,
        f"an integer in [1, frames_per_batch = {fpb}]",
    )
    check(
        cfg,
        "trainer.total_frames",
        lambda v: is_int(v) and v >= fpb,
        f"an integer at least frames_per_batch ({fpb})",
    )
    positive_int(cfg, "trainer.num_epochs")
    positive_int(cfg, "trainer.optim_steps_per_batch")
    check(cfg, "trainer.seed", lambda v: is_int(v) and v >= 0, "a non-negative integer")
    check(cfg, "resume", lambda v: v is True or v is False or v == "auto", "true, false or auto")
    check(cfg, "trainer.uncertainty", lambda v: is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    positive_int(cfg, "trainer.window")
    positive_number(cfg, "trainer.eps")
    for key in ("test.interval", "test.episodes", "test.max_steps"):
        positive_int(cfg, key)


def _collector_workers(cfg: DictConfig) -> int:
    """The collector's worker processes (1 for ``Collector``), after refusing a class that is
    not a collector, an asynchronous one, and a multi-process one without ``num_workers``."""
    target = check(cfg, COLLECTOR_KEY, lambda v: isinstance(v, str), "a collector class path")
    try:
        cls = get_class(target)
    except Exception:  # noqa: BLE001 - Hydra wraps the import error
        cls = None
    if not (isinstance(cls, type) and issubclass(cls, BaseCollector)):
        raise ConfigError(
            COLLECTOR_KEY,
            target,
            "a TorchRL collector class, e.g. torchrl.collectors.Collector or "
            "torchrl.collectors.MultiSyncCollector",
        )
    keywords = OmegaConf.to_container(cfg.trainer.collector, resolve=False)
    try:
        check_synchronous(cls, {k: keywords.get(k) for k in ("backend", "sync")})
    except ValueError as err:
        raise ConfigError(COLLECTOR_KEY, target, str(err)) from None
    if not issubclass(cls, MultiCollector):
        return 1
    workers = keywords.get("num_workers")
    if not (is_int(workers) and workers >= 1):
        raise ConfigError(
            "trainer.collector.num_workers",
            workers,
            f"a positive integer: {cls.__name__} steps the env in that many worker processes "
            "(+trainer.collector.num_workers=N)",
        )
    return workers
