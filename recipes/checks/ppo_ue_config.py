"""Validation of the recipe's config before any work, with one-line errors.

Every check names the key, the value it got and what is allowed, so that a typo
in a sweep of dozens of runs is caught at once.
"""

from __future__ import annotations

import importlib.util
import numbers
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, ListConfig

from recipes.builders.factories import ACTIVATIONS, LOSSES, resolve_device
from recipes.builders.vector_env import non_box_spaces
from recipes.evaluation.video import LOGGER_VIDEO_PACKAGES, missing_video_packages

COMPILE_KEYS = ("step", "advantage", "policy", "loss")  # the compile.* switches
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")
LOGGER_PACKAGES = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


class ConfigError(ValueError):
    """A config value outside what the recipe accepts."""

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        super().__init__(f"config error: {key}={value!r} is invalid: {allowed}")
        self.key, self.value, self.allowed = key, value, allowed


def _get(cfg: DictConfig, key: str) -> Any:
    node: Any = cfg
    for part in key.split("."):
        if not isinstance(node, DictConfig) or part not in node:
            raise ConfigError(key, None, "the key is missing")
        node = node[part]
    return node


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check(cfg, key: str, ok: Callable[[Any], bool], allowed: str) -> Any:
    value = _get(cfg, key)
    if not ok(value):
        raise ConfigError(key, value, allowed)
    return value


def _positive_int(cfg, key):
    return _check(cfg, key, lambda v: _is_int(v) and v >= 1, "a positive integer")


def _positive_number(cfg, key):
    return _check(cfg, key, lambda v: _is_number(v) and v > 0, "a positive number")


def _boolean(cfg, key):
    return _check(cfg, key, lambda v: isinstance(v, bool), "true or false")


def _choice(cfg, key, choices):
    return _check(cfg, key, lambda v: v in choices, f"one of {', '.join(choices)}")


def _device(cfg, key):
    """``auto``, ``cpu``, or a CUDA device that this machine has."""
    import torch

    value = _get(cfg, key)
    if value in ("auto", "cpu"):
        return value
    try:
        device = torch.device(value)
    except (RuntimeError, TypeError):
        raise ConfigError(key, value, "auto, cpu or cuda[:N]") from None
    if device.type != "cuda":
        raise ConfigError(key, value, "auto, cpu or cuda[:N]")
    if not torch.cuda.is_available():
        raise ConfigError(key, value, "a CUDA device, and this machine has none; use auto or cpu")
    if device.index is not None and device.index >= torch.cuda.device_count():
        raise ConfigError(key, value, f"one of the {torch.cuda.device_count()} CUDA devices")
    return value


def _hidden(cfg, key):
    return _check(
        cfg,
        key,
        lambda v: isinstance(v, ListConfig | list) and all(_is_int(x) and x >= 1 for x in v),
        "a list of positive integers, e.g. [64, 64]",
    )


def _seed_and_resume(cfg) -> None:
    _check(cfg, "seed", lambda v: _is_int(v) and v >= 0, "a non-negative integer")
    _check(cfg, "resume", lambda v: v is True or v is False or v == "auto", "true, false or auto")


def _total_frames(cfg, fpb: int) -> None:
    _check(
        cfg,
        "collector.total_frames",
        lambda v: _is_int(v) and v >= fpb,
        f"an integer at least collector.frames_per_batch ({fpb})",
    )


def _minibatch_size(cfg, fpb: int) -> None:
    _check(
        cfg,
        "optim.minibatch_size",
        lambda v: _is_int(v) and 1 <= v <= fpb,
        f"an integer in [1, collector.frames_per_batch = {fpb}]",
    )


def _ue(cfg) -> None:
    _check(cfg, "ue.uncertainty", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    _positive_number(cfg, "ue.eps")


def cpp_compiler() -> str | None:
    """The C++ compiler torch.compile's CPU backend would call (``$CXX``, else g++, clang++ or
    c++ on the PATH), or None."""
    candidates = [os.environ["CXX"]] if os.environ.get("CXX") else ["g++", "clang++", "c++"]
    return next((path for name in candidates if (path := shutil.which(name))), None)


def config_store_clashes(configs: str | Path) -> list[str]:
    """The recipe's config options (``configs/<group>/<name>.yaml``) that Hydra's ConfigStore
    also holds: importing TorchRL's trainer configs (``torchrl_ue.trainers`` does) stores
    ``logger/csv``, ``loss/a2c`` and others, and Hydra would merge those schemas into the
    recipe's options of the same names."""
    store, clashes = ConfigStore.instance(), []
    for group in sorted(p for p in Path(configs).iterdir() if p.is_dir()):
        try:
            stored = set(store.list(group.name))
        except OSError:  # the store has no such group
            continue
        clashes += [
            f"{group.name}/{f.stem}" for f in sorted(group.glob("*.yaml")) if f.name in stored
        ]
    return clashes


# config groups that were renamed: an override of the old name gets the new one in its error
RENAMED_GROUPS = {"loss": "objective", "logger": "log"}


def renamed_group_override(overrides: list[str]) -> str | None:
    """A one-line error for the first override that picks an option of a renamed group
    (``loss=a2c``: the group is ``objective`` now), or None. Keys inside the groups' nodes
    (``loss.clip_epsilon=0.1``, ``logger.project=x``) are not group overrides and pass."""
    for override in overrides:
        group, sep, value = override.lstrip("+~").partition("=")
        if sep and group in RENAMED_GROUPS:
            new = RENAMED_GROUPS[group]
            return (
                f"config error: {override}: the config group {group!r} is named {new!r}; pass "
                f"{new}={value} ({group}.* keys are set as before)"
            )
    return None


def known_env_ids() -> set[str]:
    import gymnasium as gym

    return set(gym.envs.registry)


def _non_box_spaces(name: str) -> str:
    """Which of the env's spaces the recipe's vector env and Gaussian policy cannot take
    (``vector_env.non_box_spaces``), as words; "" if none."""
    import gymnasium as gym

    env = gym.make(name, disable_env_checker=True)
    try:
        kinds = non_box_spaces(env.observation_space, env.action_space)
    finally:
        env.close()
    return ", ".join(f"its {what} space is {kind}" for what, kind in kinds.items())


def env_name(cfg: DictConfig, key: str = "env.name") -> str:
    """A registered gymnasium id whose spaces are Boxes (what the vector env and the Gaussian
    policy take)."""
    name = _check(cfg, key, lambda v: isinstance(v, str) and v != "", "a gymnasium env id")
    if name not in known_env_ids():
        raise ConfigError(key, name, "a registered gymnasium env id, e.g. Walker2d-v5")
    not_boxes = _non_box_spaces(name)
    if not_boxes:
        raise ConfigError(key, name, f"an env with Box observations and actions ({not_boxes})")
    return name


def validate(cfg: DictConfig) -> None:
    """Raises :class:`ConfigError` for the first value the recipe cannot run with."""
    _seed_and_resume(cfg)
    _positive_int(cfg, "threads.collect")
    _positive_int(cfg, "threads.train")
    _device(cfg, "device")
    for part in COMPILE_KEYS:
        _boolean(cfg, f"compile.{part}")
    if _get(cfg, "compile.step") and _get(cfg, "compile.loss"):
        raise ConfigError(
            "compile.loss",
            True,
            "false with compile.step=true (the compiled update holds the loss)",
        )
    _check(
        cfg,
        "compile.mode",
        lambda v: v is None or v in COMPILE_MODES,
        f"null or one of {', '.join(COMPILE_MODES)}",
    )
    # what compiles for the CPU: the collector's policy always, the rest unless on CUDA
    on_cpu = resolve_device(_get(cfg, "device")).type == "cpu"
    compiled = [
        part
        for part in COMPILE_KEYS
        if _get(cfg, f"compile.{part}") and (on_cpu or part == "policy")
    ]
    if compiled and not cpp_compiler():
        off = " ".join(f"compile.{part}=false" for part in compiled)
        raise ConfigError(
            f"compile.{compiled[0]}",
            True,
            "needs a C++ compiler for torch.compile on the CPU (none found: install g++ or set "
            f"CXX), or pass {off}",
        )

    env_name(cfg)
    envs = _positive_int(cfg, "collector.envs")
    workers = _positive_int(cfg, "collector.workers")
    if envs % workers:
        raise ConfigError(
            "collector.workers",
            workers,
            f"a divisor of collector.envs ({envs}), each worker stepping the same number of envs",
        )
    num_envs = _positive_int(cfg, "env.num_envs")
    if num_envs * workers != envs:
        raise ConfigError(
            "env.num_envs",
            num_envs,
            f"collector.envs / collector.workers ({envs} / {workers}); "
            "set collector.envs (all workers' envs) instead",
        )
    _positive_int(cfg, "env.max_episode_steps")
    _boolean(cfg, "env.normalize_obs")

    fpb = _positive_int(cfg, "collector.frames_per_batch")
    if fpb % envs:
        raise ConfigError(
            "collector.frames_per_batch", fpb, f"a multiple of collector.envs ({envs})"
        )
    _total_frames(cfg, fpb)

    _ue(cfg)

    _hidden(cfg, "policy.hidden")
    _choice(cfg, "policy.activation", tuple(ACTIVATIONS))
    distribution = _choice(cfg, "policy.distribution", ("normal", "tanh_normal"))
    if distribution == "tanh_normal" and _get(cfg, "device") != "cpu":
        import torch

        if _get(cfg, "device") != "auto" or torch.cuda.is_available():
            raise ConfigError(
                "policy.distribution",
                distribution,
                "normal with a CUDA device (TanhNormal's bounds are tensors outside the module "
                "state, so the CPU collector's copy of the policy would keep them on the GPU)",
            )
    _choice(cfg, "policy.std", ("scheduled", "learned"))
    _check(cfg, "policy.log_std_init", _is_number, "a number")
    _check(cfg, "policy.log_std_end", _is_number, "a number")
    _positive_int(cfg, "policy.annealing_frames")
    _positive_number(cfg, "policy.head_gain")
    _hidden(cfg, "critic.hidden")
    _choice(cfg, "critic.activation", tuple(ACTIVATIONS))

    _positive_number(cfg, "optim.lr")
    _boolean(cfg, "optim.anneal_lr")
    _positive_number(cfg, "optim.adam_eps")
    _positive_int(cfg, "optim.epochs")
    _minibatch_size(cfg, fpb)
    _positive_number(cfg, "optim.max_grad_norm")
    _check(cfg, "advantage.gamma", lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]")
    _check(cfg, "advantage.lmbda", lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]")

    loss = _choice(cfg, "loss.name", LOSSES)
    if loss in ("clip_ppo",):
        _check(
            cfg, "loss.clip_epsilon", lambda v: _is_number(v) and 0 < v < 1, "a number in (0, 1)"
        )
    if loss == "klpen_ppo":
        _positive_number(cfg, "loss.dtarg")
        _positive_number(cfg, "loss.beta")
    for key in ("loss.critic_coeff", "loss.entropy_coeff"):
        if loss != "reinforce":
            _check(cfg, key, lambda v: _is_number(v) and v >= 0, "a non-negative number")

    _positive_int(cfg, "eval.episodes")
    _positive_int(cfg, "eval.max_steps")
    _positive_int(cfg, "eval.interval")
    _positive_int(cfg, "eval.workers")
    _check(
        cfg,
        "eval.final_horizons",
        lambda v: isinstance(v, ListConfig | list) and all(_is_int(x) and x >= 1 for x in v),
        "a list of positive integers (extra test horizons at the end), e.g. [1000]",
    )
    video = _boolean(cfg, "eval.video")
    _positive_int(cfg, "eval.video_steps")
    _check(cfg, "eval.video_size", lambda v: _is_int(v) and v >= 16, "an integer of at least 16")
    _positive_int(cfg, "checkpoint.interval")

    backend = _choice(cfg, "logger.backend", tuple(LOGGER_PACKAGES))
    package = LOGGER_PACKAGES[backend]
    if package and importlib.util.find_spec(package) is None:
        raise ConfigError(
            "logger.backend", backend, f"needs the {package!r} package: pip install {package}"
        )
    if video:
        if backend not in LOGGER_VIDEO_PACKAGES:
            raise ConfigError(
                "eval.video", True, "one of csv, tensorboard, wandb as logger.backend"
            )
        missing = missing_video_packages(backend)
        if missing:
            raise ConfigError(
                "eval.video",
                True,
                f"the {backend} logger's videos need {' and '.join(missing)}: pip install "
                + ('-e ".[video]"' if backend == "csv" else " ".join(missing)),
            )
