"""The checks every app's config validation is made of: each names the key, the value it got
and what is allowed, as one :class:`ConfigError` line, so that a typo in a sweep of dozens of
runs is caught at once. Nothing here imports a simulator."""

from __future__ import annotations

import importlib.util
import numbers
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, ListConfig

# what each logger backend needs to write a video, beside itself
VIDEO_PACKAGES = ("imageio", "imageio_ffmpeg")
LOGGER_VIDEO_PACKAGES = {"csv": VIDEO_PACKAGES, "tensorboard": ("moviepy",), "wandb": ("moviepy",)}


class ConfigError(ValueError):
    """A config value outside what the recipe accepts."""

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        super().__init__(f"config error: {key}={value!r} is invalid: {allowed}")
        self.key, self.value, self.allowed = key, value, allowed


def get(cfg: DictConfig, key: str) -> Any:
    node: Any = cfg
    for part in key.split("."):
        if not isinstance(node, DictConfig) or part not in node:
            raise ConfigError(key, None, "the key is missing")
        node = node[part]
    return node


def is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def check(cfg, key: str, ok: Callable[[Any], bool], allowed: str) -> Any:
    value = get(cfg, key)
    if not ok(value):
        raise ConfigError(key, value, allowed)
    return value


def positive_int(cfg, key):
    return check(cfg, key, lambda v: is_int(v) and v >= 1, "a positive integer")


def positive_number(cfg, key):
    return check(cfg, key, lambda v: is_number(v) and v > 0, "a positive number")


def boolean(cfg, key):
    return check(cfg, key, lambda v: isinstance(v, bool), "true or false")


def choice(cfg, key, choices):
    return check(cfg, key, lambda v: v in choices, f"one of {', '.join(choices)}")


def device(cfg, key):
    """``auto``, ``cpu``, or a CUDA device that this machine has."""
    import torch

    value = get(cfg, key)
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


def hidden(cfg, key):
    return check(
        cfg,
        key,
        lambda v: isinstance(v, ListConfig | list) and all(is_int(x) and x >= 1 for x in v),
        "a list of positive integers, e.g. [64, 64]",
    )


def seed_and_resume(cfg) -> None:
    check(cfg, "seed", lambda v: is_int(v) and v >= 0, "a non-negative integer")
    check(cfg, "resume", lambda v: v is True or v is False or v == "auto", "true, false or auto")


def total_frames(cfg, fpb: int) -> None:
    check(
        cfg,
        "collector.total_frames",
        lambda v: is_int(v) and v >= fpb,
        f"an integer at least collector.frames_per_batch ({fpb})",
    )


def minibatch_size(cfg, fpb: int) -> None:
    check(
        cfg,
        "optim.minibatch_size",
        lambda v: is_int(v) and 1 <= v <= fpb,
        f"an integer in [1, collector.frames_per_batch = {fpb}]",
    )


def ue(cfg) -> None:
    check(cfg, "ue.uncertainty", lambda v: is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    positive_int(cfg, "ue.window")
    positive_number(cfg, "ue.eps")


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


def missing_video_packages(backend: str = "csv") -> list[str]:
    """The packages that writing a video through ``backend`` needs and this Python lacks."""
    return [
        p for p in LOGGER_VIDEO_PACKAGES.get(backend, ()) if importlib.util.find_spec(p) is None
    ]
