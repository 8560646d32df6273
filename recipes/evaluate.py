"""Evaluate, watch and export the trained policy of a run directory.

    python recipes/evaluate.py RUN_DIR                         # the run's own final evaluation, again
    python recipes/evaluate.py RUN_DIR --episodes 100 --horizon 1000 --seed 7
    python recipes/evaluate.py RUN_DIR --video hopper.mp4      # + the first test episode as an MP4
    python recipes/evaluate.py RUN_DIR --export policy.pt2 --no-eval   # torch.export program only

RUN_DIR is a run of ``recipes/ppo_ue.py`` or ``recipes/mappo_ue.py`` (``checkpoint.pt``) or of
``recipes/ppo_ue_trainer.py`` (``trainer.pt``); a VMAS run is evaluated and exported (its
program takes ``[N, agents, obs]``), not recorded (VMAS renders through pyglet, which needs a
display). Without options the episodes, horizon and seeds
are the run's own test episodes, so the mean printed is that of the run's final evaluation
(``RUN_DIR/test.csv``'s last row at the run's horizon). Each evaluation writes one row per
episode to ``RUN_DIR/eval/<name>.csv`` and its summary, with the command that made it, to
``RUN_DIR/eval/<name>.json``. Bad input (no run, a checkpoint its config cannot rebuild, a
corrupt file, an unknown option) gives one line and exit status 2, and nothing is written.
"""

from __future__ import annotations

import gc

if __name__ == "__main__":
    gc.disable()  # the imports below without cyclic collections (settle.resume_collections)

import argparse
import csv
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy import stats
from tqdm import tqdm

from recipes.builders.settle import resume_collections
from recipes.checks import cli
from recipes.evaluation.episodes import episode_blocks
from recipes.evaluation.export import as_tensordict_policy, deterministic_policy, export_policy
from recipes.evaluation.trained import RunLoadError, TrainedRun, load_run
from recipes.evaluation.video import (
    VideoUnavailable,
    check_rendering,
    record_episodes,
    require_mp4_writer,
    write_mp4,
)

if __name__ == "__main__":
    resume_collections()  # the imported heap frozen, the cyclic collector on again

EVAL_DIR = "eval"


class UsageError(Exception):
    """Bad input: one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's hook: one line instead of the usage
        raise UsageError(f"error: {message} (see --help)")


def _suffixed(suffix: str):
    def path(text: str) -> Path:
        if not text.endswith(suffix):
            raise argparse.ArgumentTypeError(f"{text!r} does not end in {suffix}")
        return Path(text)

    return path


def parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="recipes/evaluate.py",
        description="Deterministic test episodes, an MP4 and a torch.export program of a run.",
    )
    p.add_argument(
        "run_dir", type=Path, help="a run directory of ppo_ue.py, mappo_ue.py or ppo_ue_trainer.py"
    )
    p.add_argument(
        "--episodes", type=cli.count, metavar="N", help="test episodes (default: the run's)"
    )
    p.add_argument(
        "--horizon", type=cli.count, metavar="H", help="steps per episode (default: the run's)"
    )
    p.add_argument(
        "--seed",
        type=cli.seed,
        metavar="S",
        help="episode i is seeded SEED + i (default: the run's)",
    )
    p.add_argument(
        "--video",
        type=_suffixed(".mp4"),
        metavar="OUT.mp4",
        help="record the first episode(s) to OUT.mp4",
    )
    p.add_argument(
        "--video-episodes", type=cli.count, default=1, metavar="K", help="episodes in the video"
    )
    p.add_argument(
        "--video-size", type=cli.count, default=480, metavar="PX", help="frame size in pixels"
    )
    p.add_argument(
        "--export", type=_suffixed(".pt2"), metavar="OUT.pt2", help="write a torch.export program"
    )
    p.add_argument("--no-eval", action="store_true", help="skip the test episodes")
    return p


def confidence_interval(returns: torch.Tensor, level: float = 0.95) -> tuple[float, float]:
    """Student's t interval of the mean (nan with one episode)."""
    n = returns.numel()
    if n < 2:
        return math.nan, math.nan
    mean, sem = returns.mean().item(), returns.std().item() / math.sqrt(n)
    if sem == 0:
        return mean, mean
    low, high = stats.t.interval(level, n - 1, loc=mean, scale=sem)
    return float(low), float(high)


def run_episodes(
    run: TrainedRun, episodes: int, horizon: int, seed: int, policy=None, desc="test episodes"
):
    """``(returns, lengths)`` of ``episodes`` episodes of ``policy`` (default: the run's actor),
    stepped side by side in the run's own blocks (``TrainedRun.test_blocks``, one after
    another) so that the run's evaluation repeats bit for bit, with a progress bar over the
    steps."""
    policy = run.actor if policy is None else policy
    blocks = episode_blocks(episodes, run.test_blocks)
    bar = tqdm(total=len(blocks) * horizon, unit="steps", desc=desc, dynamic_ncols=True)
    finished = 0
    results = []
    torch.set_num_threads(1)  # per-step forwards are small (as in the recipe's evaluation)
    try:
        for start, stop in blocks:
            steps = -1  # the first call is the reset

            def progress(active: torch.Tensor, before: int = finished, size: int = stop - start):
                nonlocal steps
                steps += 1
                if steps:
                    bar.update(1)
                    bar.set_postfix(finished=f"{before + size - int(active.sum())}/{episodes}")

            results.append(run.run_block(policy, start, stop, horizon, seed, on_step=progress))
            finished += stop - start
            bar.update(horizon - steps)  # a block whose episodes all ended before the horizon
    finally:
        bar.close()
    return torch.cat([r for r, _ in results]), torch.cat([n for _, n in results])


def write_episodes(
    run: TrainedRun, returns, lengths, horizon: int, seed: int, command: str, exported=None
):
    """``RUN_DIR/eval/<name>.csv`` (one row per episode; ``exported``: the exported program's
    return of each, a column ``exported_return``) and ``<name>.json`` (the summary)."""
    out = run.run_dir / EVAL_DIR
    out.mkdir(exist_ok=True)
    name = f"f{run.frames}_h{horizon}_n{returns.numel()}_s{seed}"
    with (out / f"{name}.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["episode", "seed", "return", "length"]
            + (["exported_return"] if exported is not None else [])
        )
        for i, (ret, length) in enumerate(zip(returns.tolist(), lengths.tolist())):
            extra = [] if exported is None else [repr(exported[i].item())]
            writer.writerow([i, seed + i, repr(ret), length, *extra])
    low, high = confidence_interval(returns)
    summary = {
        "command": command,
        "run_dir": str(run.run_dir),
        "checkpoint": str(run.checkpoint),
        "frames": run.frames,
        "env": run.env_name,
        "horizon": horizon,
        "episodes": returns.numel(),
        "seed": seed,
        "test_return_mean": returns.mean().item(),
        "test_return_std": returns.std().item() if returns.numel() > 1 else 0.0,
        "ci95": [low, high],
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    (out / f"{name}.json").write_text(json.dumps(summary, indent=2) + "\n")
    return out / f"{name}.csv", summary


def check_export(run: TrainedRun, program: Path, episodes: int, horizon: int, seed: int):
    """The exported program on the same test episodes as the actor it was exported from, with
    the actor's actions clamped to the action bounds as the program's are (MuJoCo's control
    cost reads the unclamped action, so the plain actor's returns differ where it leaves the
    bounds): the program's return of each episode, and one line with both means and the
    largest gap of one episode's return."""
    keys = (run.observation_key, run.actor.dist_sample_keys[0])
    eager = deterministic_policy(run.actor, _act_dim(run), run.observation_key)
    policies = {
        "exported program": as_tensordict_policy(torch.export.load(program).module(), *keys),
        "clamped actor": as_tensordict_policy(eager, *keys),
    }
    returns = {
        name: run_episodes(run, episodes, horizon, seed, policy, name)[0]
        for name, policy in policies.items()
    }
    exported, clamped = returns.values()
    gap = (exported - clamped).abs().max().item()
    return exported, (
        f"exported program on the same episodes: {exported.mean().item():.1f}; the actor, its "
        f"actions clamped to the bounds as the program's are: {clamped.mean().item():.1f} "
        f"(largest gap of one episode's return: {gap:.3g})"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = parser().parse_args(argv)
        run = load_run(args.run_dir)
        if args.video is not None:  # before anything is written
            if run.family != "gym":
                raise UsageError(
                    f"error: --video records gymnasium (MuJoCo) runs; {run.env_name} is a VMAS "
                    "scenario, which renders through pyglet and needs a display"
                )
            require_mp4_writer()
            check_rendering(run.env_name)
    except (UsageError, RunLoadError, VideoUnavailable) as err:
        message = str(err)
        print(message if message.startswith("error") else f"error: {message}", file=sys.stderr)
        return 2
    episodes = args.episodes or run.episodes
    horizon = args.horizon or run.horizon
    seed = run.test_seed if args.seed is None else args.seed
    command = shlex.join(["python", "recipes/evaluate.py", *argv])
    written: list[str] = []
    print(f"{run.env_name}, {run.app} run {run.run_dir}: policy of {run.frames:,} frames")

    if args.export is not None:
        shape = _observation_shape(run)
        path = export_policy(run.actor, shape, _act_dim(run), args.export, run.observation_key)
        dims = " x ".join(["N", *map(str, shape)])
        written.append(
            f"torch.export program: {path} (torch.export.load(path).module(): [{dims}] -> actions)"
        )

    if not args.no_eval:
        returns, lengths = run_episodes(run, episodes, horizon, seed)
        exported = None
        if args.export is not None:
            exported, check = check_export(run, args.export, episodes, horizon, seed)
        table, summary = write_episodes(run, returns, lengths, horizon, seed, command, exported)
        low, high = summary["ci95"]
        print(
            f"test return (horizon {horizon}, {episodes} episodes, seeds {seed}..{seed + episodes - 1})"
            f": {summary['test_return_mean']:.1f} ± {summary['test_return_std']:.1f} "
            f"(95 % CI [{low:.1f}, {high:.1f}])"
        )
        written.append(f"episodes: {table} (summary and command: {table.with_suffix('.json')})")
        if exported is not None:
            print(check)

    if args.video is not None:
        clips, fps = record_episodes(
            run.actor,
            run.env_name,
            horizon,
            seed,
            episodes=args.video_episodes,
            size=args.video_size,
            progress=True,
        )
        frames = sum(len(c) for c in clips)
        write_mp4(args.video, np.concatenate(clips), fps)
        written.append(f"video: {args.video} ({args.video_episodes} episode(s), {frames} frames)")

    for line in written:
        print(line)
    return 0


def _observation_shape(run: TrainedRun) -> tuple[int, ...]:
    """One observation's shape: ``(obs_dim,)``, or ``(agents, obs_dim)`` for a VMAS run."""
    env = run.make_env(1, 2)
    try:
        return tuple(int(d) for d in env.observation_spec[run.observation_key].shape[1:])
    finally:
        env.close()


def _act_dim(run: TrainedRun) -> int:
    return int(run.actor.spec[run.actor.dist_sample_keys[0]].shape[-1])


if __name__ == "__main__":
    raise SystemExit(main())
