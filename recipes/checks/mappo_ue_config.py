"""Validation of recipes/mappo_ue.py's config: the first value it cannot run with, as one
:class:`~recipes.checks.ppo_ue_config.ConfigError` line, before anything is built or written."""

from __future__ import annotations

from omegaconf import DictConfig

from recipes.checks.toolkit import (
    ConfigError,
    boolean,
    check,
    choice,
    hidden,
    is_number,
    minibatch_size,
    positive_int,
    positive_number,
    seed_and_resume,
    total_frames,
    ue,
)


def vmas_scenarios() -> list[str]:
    import vmas

    return sorted(vmas.scenarios)


def validate_mappo(cfg: DictConfig) -> None:
    """Raises :class:`ConfigError` for the first value recipes/mappo_ue.py cannot run with."""
    seed_and_resume(cfg)
    positive_int(cfg, "threads")
    try:
        scenarios = vmas_scenarios()
    except ImportError:
        raise ConfigError(
            "env.name",
            cfg.env.name,
            'a VMAS scenario, with VMAS installed: pip install -e ".[multiagent]"',
        ) from None
    choice(cfg, "env.name", tuple(scenarios))
    positive_int(cfg, "env.n_agents")
    steps = positive_int(cfg, "env.max_steps")
    choice(cfg, "model.algorithm", ("mappo", "ippo"))
    boolean(cfg, "model.share_params")
    hidden(cfg, "model.hidden")

    fpb = positive_int(cfg, "collector.frames_per_batch")
    if fpb % steps:
        raise ConfigError(
            "collector.frames_per_batch",
            fpb,
            f"a multiple of env.max_steps ({steps}): each batch holds whole episodes of "
            "frames_per_batch / max_steps envs",
        )
    total_frames(cfg, fpb)
    positive_int(cfg, "optim.epochs")
    minibatch_size(cfg, fpb)
    positive_number(cfg, "optim.lr")
    positive_number(cfg, "optim.max_grad_norm")
    check(cfg, "loss.clip_epsilon", lambda v: is_number(v) and 0 < v < 1, "a number in (0, 1)")
    check(cfg, "loss.entropy_coeff", lambda v: is_number(v) and v >= 0, "a non-negative number")
    check(cfg, "loss.gamma", lambda v: is_number(v) and 0 < v <= 1, "a number in (0, 1]")
    check(cfg, "loss.lmbda", lambda v: is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    boolean(cfg, "ue.gate")
    ue(cfg)
    positive_int(cfg, "eval.episodes")
    positive_int(cfg, "eval.interval")
    positive_int(cfg, "checkpoint.interval")
