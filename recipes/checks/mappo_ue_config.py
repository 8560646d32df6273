"""Validation of recipes/mappo_ue.py's config: the first value it cannot run with, as one
:class:`~recipes.checks.ppo_ue_config.ConfigError` line, before anything is built or written."""

from __future__ import annotations

from omegaconf import DictConfig

from recipes.checks.ppo_ue_config import (
    ConfigError,
    _boolean,
    _check,
    _choice,
    _hidden,
    _is_number,
    _minibatch_size,
    _positive_int,
    _positive_number,
    _seed_and_resume,
    _total_frames,
    _ue,
)


def vmas_scenarios() -> list[str]:
    import vmas

    return sorted(vmas.scenarios)


def validate_mappo(cfg: DictConfig) -> None:
    """Raises :class:`ConfigError` for the first value recipes/mappo_ue.py cannot run with."""
    _seed_and_resume(cfg)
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
    _total_frames(cfg, fpb)
    _positive_int(cfg, "optim.epochs")
    _minibatch_size(cfg, fpb)
    _positive_number(cfg, "optim.lr")
    _positive_number(cfg, "optim.max_grad_norm")
    _check(cfg, "loss.clip_epsilon", lambda v: _is_number(v) and 0 < v < 1, "a number in (0, 1)")
    _check(cfg, "loss.entropy_coeff", lambda v: _is_number(v) and v >= 0, "a non-negative number")
    _check(cfg, "loss.gamma", lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]")
    _check(cfg, "loss.lmbda", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    _boolean(cfg, "ue.gate")
    _ue(cfg)
    _positive_int(cfg, "eval.episodes")
    _positive_int(cfg, "eval.interval")
    _positive_int(cfg, "checkpoint.interval")
