"""Validation of the recipe's config before any work, with one-line errors.

Every check names the key, the value it got and what is allowed, so that a typo
in a sweep of dozens of runs is caught at once.
"""

from __future__ import annotations

import importlib.util
import os
import shutil

from omegaconf import DictConfig, ListConfig

from recipes.builders.factories import ACTIVATIONS, LOSSES, resolve_device
from recipes.builders.vector_env import non_box_spaces
from recipes.checks.toolkit import (
    LOGGER_VIDEO_PACKAGES,
    ConfigError,
    boolean,
    check,
    choice,
    device,
    get,
    hidden,
    is_int,
    is_number,
    minibatch_size,
    missing_video_packages,
    positive_int,
    positive_number,
    seed_and_resume,
    total_frames,
    ue,
)

COMPILE_KEYS = ("step", "advantage", "policy", "loss")  # the compile.* switches
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")
LOGGER_PACKAGES = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def cpp_compiler() -> str | None:
    """The C++ compiler torch.compile's CPU backend would call (``$CXX``, else g++, clang++ or
    c++ on the PATH), or None."""
    candidates = [os.environ["CXX"]] if os.environ.get("CXX") else ["g++", "clang++", "c++"]
    return next((path for name in candidates if (path := shutil.which(name))), None)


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
    name = check(cfg, key, lambda v: isinstance(v, str) and v != "", "a gymnasium env id")
    if name not in known_env_ids():
        raise ConfigError(key, name, "a registered gymnasium env id, e.g. Walker2d-v5")
    not_boxes = _non_box_spaces(name)
    if not_boxes:
        raise ConfigError(key, name, f"an env with Box observations and actions ({not_boxes})")
    return name


def validate(cfg: DictConfig) -> None:
    """Raises :class:`ConfigError` for the first value the recipe cannot run with."""
    seed_and_resume(cfg)
    positive_int(cfg, "threads.collect")
    positive_int(cfg, "threads.train")
    device(cfg, "device")
    for part in COMPILE_KEYS:
        boolean(cfg, f"compile.{part}")
    boolean(cfg, "compile.narrow_guards")
    for part in ("step", "loss"):  # the parts that hold the loss's forward
        if get(cfg, "loss.name") == "klpen_ppo" and get(cfg, f"compile.{part}"):
            raise ConfigError(
                f"compile.{part}",
                True,
                "false with objective=klpen_ppo (KLPENPPOLoss rescales its KL coefficient in "
                "place through .data in its forward, which torch.compile cannot keep in a graph)",
            )
    if get(cfg, "compile.step") and get(cfg, "compile.loss"):
        raise ConfigError(
            "compile.loss",
            True,
            "false with compile.step=true (the compiled update holds the loss)",
        )
    check(
        cfg,
        "compile.mode",
        lambda v: v is None or v in COMPILE_MODES,
        f"null or one of {', '.join(COMPILE_MODES)}",
    )
    # what compiles for the CPU: the collector's policy always, the rest unless on CUDA
    on_cpu = resolve_device(get(cfg, "device")).type == "cpu"
    compiled = [
        part
        for part in COMPILE_KEYS
        if get(cfg, f"compile.{part}") and (on_cpu or part == "policy")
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
    envs = positive_int(cfg, "collector.envs")
    workers = positive_int(cfg, "collector.workers")
    if envs % workers:
        raise ConfigError(
            "collector.workers",
            workers,
            f"a divisor of collector.envs ({envs}), each worker stepping the same number of envs",
        )
    num_envs = positive_int(cfg, "env.num_envs")
    if num_envs * workers != envs:
        raise ConfigError(
            "env.num_envs",
            num_envs,
            f"collector.envs / collector.workers ({envs} / {workers}); "
            "set collector.envs (all workers' envs) instead",
        )
    positive_int(cfg, "env.max_episode_steps")
    boolean(cfg, "env.normalize_obs")

    fpb = positive_int(cfg, "collector.frames_per_batch")
    if fpb % envs:
        raise ConfigError(
            "collector.frames_per_batch", fpb, f"a multiple of collector.envs ({envs})"
        )
    total_frames(cfg, fpb)

    ue(cfg)

    hidden(cfg, "policy.hidden")
    choice(cfg, "policy.activation", tuple(ACTIVATIONS))
    distribution = choice(cfg, "policy.distribution", ("normal", "tanh_normal"))
    if distribution == "tanh_normal" and get(cfg, "device") != "cpu":
        import torch

        if get(cfg, "device") != "auto" or torch.cuda.is_available():
            raise ConfigError(
                "policy.distribution",
                distribution,
                "normal with a CUDA device (TanhNormal's bounds are tensors outside the module "
                "state, so the CPU collector's copy of the policy would keep them on the GPU)",
            )
    choice(cfg, "policy.std", ("scheduled", "learned"))
    check(cfg, "policy.log_std_init", is_number, "a number")
    check(cfg, "policy.log_std_end", is_number, "a number")
    positive_int(cfg, "policy.annealing_frames")
    positive_number(cfg, "policy.head_gain")
    hidden(cfg, "critic.hidden")
    choice(cfg, "critic.activation", tuple(ACTIVATIONS))

    positive_number(cfg, "optim.lr")
    boolean(cfg, "optim.anneal_lr")
    positive_number(cfg, "optim.adam_eps")
    positive_int(cfg, "optim.epochs")
    minibatch_size(cfg, fpb)
    positive_number(cfg, "optim.max_grad_norm")
    check(cfg, "advantage.gamma", lambda v: is_number(v) and 0 < v <= 1, "a number in (0, 1]")
    check(cfg, "advantage.lmbda", lambda v: is_number(v) and 0 <= v <= 1, "a number in [0, 1]")

    loss = choice(cfg, "loss.name", LOSSES)
    if loss in ("clip_ppo",):
        check(cfg, "loss.clip_epsilon", lambda v: is_number(v) and 0 < v < 1, "a number in (0, 1)")
    if loss == "klpen_ppo":
        positive_number(cfg, "loss.dtarg")
        positive_number(cfg, "loss.beta")
    for key in ("loss.critic_coeff", "loss.entropy_coeff"):
        if loss != "reinforce":
            check(cfg, key, lambda v: is_number(v) and v >= 0, "a non-negative number")

    positive_int(cfg, "eval.episodes")
    positive_int(cfg, "eval.max_steps")
    positive_int(cfg, "eval.interval")
    positive_int(cfg, "eval.workers")
    check(
        cfg,
        "eval.final_horizons",
        lambda v: isinstance(v, ListConfig | list) and all(is_int(x) and x >= 1 for x in v),
        "a list of positive integers (extra test horizons at the end), e.g. [1000]",
    )
    video = boolean(cfg, "eval.video")
    positive_int(cfg, "eval.video_steps")
    check(cfg, "eval.video_size", lambda v: is_int(v) and v >= 16, "an integer of at least 16")
    positive_int(cfg, "checkpoint.interval")

    backend = choice(cfg, "logger.backend", tuple(LOGGER_PACKAGES))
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
