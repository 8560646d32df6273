"""Validation of recipes/mappo_ue.py's config: the first value it cannot run with, as one
:class:`~recipes.config_checks.ConfigError` line, before anything is built or written."""

from __future__ import annotations

from omegaconf import DictConfig

from recipes.config_checks import (
    ConfigError,
    _boolean,
    _check,
    _choice,
    _hidden,
    _is_int,
    _is_number,
    _positive_int,
    _positive_number,
)


def vmas_scenarios() -> list[str]:
    import vmas

    return sorted(vmas.scenarios)


def validate_mappo(cfg: DictConfig) -> None:
    """Raises :class:`ConfigError` for the first value recipes/mappo_ue.py cannot run with."""
    _check(cfg, "seed", lambda v: _is_int(v) and v >= 0, "a non-negative integer")
    _check(cfg, "resume", lambda v: v is True or v is False or v == "auto", "true, false or auto")
    _positive_int(cfg, "threads")
    try:
        scenarios = vmas_scenarios()
    except ImportError:
        raise ConfigError(
            "env.name",
            cfg.env.name,
            'a VMAS scenario, with VMAS installed: pip install -e ".[multiagent]"',
        ) from None
    _choice(cfg, "env.name", tuple(scenarios))
    _positive_int(cfg, "env.n_agents")
    steps = _positive_int(cfg, "env.max_steps")
    _choice(cfg, "model.algorithm", ("mappo", "ippo"))
    _boolean(cfg, "model.share_params")
    _hidden(cfg, "model.hidden")

    fpb = _positive_int(cfg, "collector.frames_per_batch")
    if fpb % steps:
        raise ConfigError(
            "collector.frames_per_batch",
            fpb,
            f"a multiple of env.max_steps ({steps}): each batch holds whole episodes of "
            "frames_per_batch / max_steps envs",
        )
    _check(
        cfg,
        "collector.total_frames",
        lambda v: _is_int(v) and v >= fpb,
        f"an integer at least collector.frames_per_batch ({fpb})",
    )
    _positive_int(cfg, "optim.epochs")
    _check(
        cfg,
        "optim.minibatch_size",
        lambda v: _is_int(v) and 1 <= v <= fpb,
        f"an integer in [1, collector.frames_per_batch = {fpb}]",
    )
    _positive_number(cfg, "optim.lr")
    _positive_number(cfg, "optim.max_grad_norm")
    _check(cfg, "loss.clip_epsilon", lambda v: _is_number(v) and 0 < v < 1, "a number in (0, 1)")
    _check(cfg, "loss.entropy_coeff", lambda v: _is_number(v) and v >= 0, "a non-negative number")
    _check(cfg, "loss.gamma", lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]")
    _check(cfg, "loss.lmbda", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    _boolean(cfg, "ue.gate")
    _check(cfg, "ue.uncertainty", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    _positive_number(cfg, "ue.eps")
    _positive_int(cfg, "eval.episodes")
    _positive_int(cfg, "eval.interval")
    _positive_int(cfg, "checkpoint.interval")
