"""Watching a policy: headless MuJoCo frames of its test episodes, MP4 files, logger clips.

Frames come from gymnasium's own ``render()`` (``render_mode="rgb_array"``) of the run's env,
on the same seeds as the test episodes: the clip of episode ``i`` is test episode ``i``.
Headless rendering needs an OpenGL backend: :func:`use_headless_gl` picks EGL unless the user
chose one (``MUJOCO_GL``). MP4s are written with ``imageio`` and ``imageio-ffmpeg`` (its own
ffmpeg binary, no torch dependency: ``pip install -e ".[video]"``). TorchRL's ``CSVLogger``
writes MP4s through ``torchcodec``, whose builds are tied to one torch release and to system
FFmpeg libraries, so :class:`MP4CSVLogger` is that logger with its videos written by imageio.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from torchrl.record.loggers import Logger, get_logger
from torchrl.record.loggers.csv import CSVLogger
from tqdm import tqdm

from recipes.builders.factories import make_env
from recipes.checks.toolkit import missing_video_packages
from recipes.evaluation.rollout import first_episodes

GL_BACKENDS = ("egl", "osmesa", "glfw")


class VideoUnavailable(RuntimeError):
    """No video can be made here (no OpenGL backend, or no encoder); the message is one line."""


def use_headless_gl() -> str:
    """Sets ``MUJOCO_GL=egl`` where the user has not set ``MUJOCO_GL``; returns the backend."""
    return os.environ.setdefault("MUJOCO_GL", "egl")


_PROBE = (
    "import gymnasium as gym; e = gym.make({name!r}, render_mode='rgb_array', width=16, "
    "height=16); e.reset(seed=0); e.render()"
)


def _probe(env_name: str, backend: str) -> str | None:
    """None when ``backend`` renders ``env_name`` in a fresh process, else its last error line."""
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE.format(name=env_name)],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    except subprocess.TimeoutExpired:
        return "timed out"
    if proc.returncode == 0:
        return None
    # the error itself, not what a half-made GL context prints when it is collected afterwards
    text = proc.stderr.split("Exception ignored in")[0]
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {proc.returncode}"


def check_rendering(env_name: str) -> None:
    """Renders one small frame of ``env_name`` in a fresh process (a failed GL context makes
    noise on its way out), or raises :class:`VideoUnavailable` naming each OpenGL backend
    tried and what went wrong with it."""
    backend = use_headless_gl()
    tried = {backend: _probe(env_name, backend) or "works"}
    if tried[backend] == "works":
        return
    for other in GL_BACKENDS:
        if other not in tried:
            tried[other] = _probe(env_name, other) or "works"
    working = [b for b, result in tried.items() if result == "works"]
    advice = (
        f"set MUJOCO_GL={working[0]}"
        if working
        else "install an OpenGL backend (EGL: apt-get install libegl1; OSMesa: apt-get install "
        "libosmesa6) and set MUJOCO_GL to it"
    )
    detail = "; ".join(f"{b}: {r}" for b, r in tried.items())
    raise VideoUnavailable(f"cannot render {env_name} (MUJOCO_GL tried: {detail}): {advice}.")


def render_fps(env) -> int:
    """The env's own frame rate (gymnasium's ``metadata["render_fps"]``), 30 when it has none."""
    return int(env.venv.metadata.get("render_fps") or 30)


@torch.no_grad()
def record_episodes(
    actor,
    env_name: str,
    horizon: int,
    seed: int,
    *,
    episodes: int = 1,
    max_steps: int | None = None,
    size: int | None = None,
    progress: bool = False,
) -> tuple[list[np.ndarray], int]:
    """Frames of test episodes ``0 .. episodes - 1`` (seeded ``seed + i``, as the test episodes
    are) under the deterministic policy, each ``[T, H, W, 3]`` uint8, and the env's frame rate.

    Args:
        actor: the policy.
        env_name: the gymnasium id.
        horizon: the episodes' horizon.
        seed: the first test seed.

    Keyword Args:
        episodes: how many episodes to record.
        max_steps: a clip of at most this many steps per episode (default: the whole episode).
        size: frame width and height (default: the env's, 480 for MuJoCo).
        progress: a progress bar over the steps.
    """
    use_headless_gl()
    env = make_env(
        env_name, episodes, horizon, seed=seed, render_mode="rgb_array", render_size=size
    )
    frames: list[list[np.ndarray]] = [[] for _ in range(episodes)]
    steps = min(horizon, max_steps or horizon)
    bar = tqdm(total=steps, unit="steps", desc="video", dynamic_ncols=True, disable=not progress)

    def grab(active: torch.Tensor) -> None:
        if active.any():
            images = env.render()
            for i in active.nonzero().flatten().tolist():
                frames[i].append(images[i])
            bar.update(1)

    try:
        fps = render_fps(env)
        first_episodes(env, actor, steps, on_step=grab)
    finally:
        bar.close()
        env.close()
    return [np.stack(f) for f in frames], fps


def require_mp4_writer() -> None:
    """Raises :class:`VideoUnavailable` (one line) unless imageio and imageio-ffmpeg are here."""
    missing = missing_video_packages("csv")
    if missing:
        raise VideoUnavailable(
            f'writing MP4 files needs {" and ".join(missing)}: pip install -e ".[video]".'
        )


def write_mp4(path: str | Path, frames: np.ndarray, fps: int) -> Path:
    """Writes ``[T, H, W, 3]`` uint8 frames to an H.264 MP4 (imageio-ffmpeg)."""
    require_mp4_writer()
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for frame in frames:
            writer.append_data(np.ascontiguousarray(frame))
    return path


class MP4CSVLogger(CSVLogger):
    """TorchRL's :class:`~torchrl.record.loggers.CSVLogger` whose videos are MP4 files written
    by imageio-ffmpeg (``<log_dir>/<exp_name>/videos/<name>_<step>.mp4``) instead of torchcodec.
    Scalars, texts and checkpoints are CSVLogger's own."""

    def __init__(self, exp_name: str, log_dir: str | None = None, video_fps: int = 30) -> None:
        super().__init__(exp_name, log_dir=log_dir, video_format="mp4", video_fps=video_fps)

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs) -> None:
        """``video``: ``[T, C, H, W]`` or ``[N, T, C, H, W]`` uint8, as for TorchRL's loggers
        (the ``N`` clips one after another)."""
        frames = video.reshape(-1, *video.shape[-3:]).permute(0, 2, 3, 1).cpu().numpy()
        tag = f"{name}_{0 if step is None else step}.mp4"
        write_mp4(
            Path(self.experiment.log_dir) / "videos" / tag,
            frames,
            kwargs.get("fps", self.video_fps),
        )


def make_logger(backend: str, run_dir: Path, project: str, video: bool) -> Logger:
    """The run's TorchRL logger (``get_logger``); with ``video``, the CSV backend is
    :class:`MP4CSVLogger`."""
    logger_name = str(run_dir / "logs")
    if video and backend == "csv":
        return MP4CSVLogger(exp_name=project, log_dir=logger_name)
    return get_logger(backend, logger_name=logger_name, experiment_name=project)


def log_clip(logger: Logger, name: str, frames: np.ndarray, fps: int, step: int) -> None:
    """One clip through the logger, as TorchRL's ``VideoRecorder`` hands it: ``[1, T, C, H, W]``."""
    video = torch.from_numpy(frames).permute(0, 3, 1, 2).unsqueeze(0)
    logger.log_video(name, video, step=step, fps=fps)
