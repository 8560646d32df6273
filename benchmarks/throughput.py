"""End-to-end training throughput: the PPO-UE recipe against Stable-Baselines3 PPO and raw stepping.

    python benchmarks/throughput.py                         # 100k frames, 3 repeats
    python benchmarks/throughput.py --frames 4096 --repeats 1 --markdown /tmp/perf.md

Contenders run in fresh processes, alternating, ``--repeats`` times each, round ``i`` with seed
``i`` for all of them: the cost of a run depends on its trajectory (MuJoCo's step costs more
with the walker's contacts, so a policy that crawls collects slower than one that walks), and
one seed for every round would measure one trajectory per contender. Every other round runs
the contenders in the reverse order, so that a machine that drifts within a round favours no
place in the order:

- ``recipe U=0.96``: ``recipes/ppo_ue.py experiment=paper`` (Walker2d-v5), U = 0.96;
- ``recipe U=1.0``: the same with U = 1.0 (the gate still computes ratios; it gates nothing);
- ``recipe U=0.96, compiled`` (``--compile``): the same with ``compile.loss=true
  compile.policy=true`` (the compile time is inside the measured loop);
- ``recipe U=0.96, <device>`` (``--device``): the same with ``device=<device>``;
- ``SB3 PPO n_envs=1`` / ``n_envs=8``: Stable-Baselines3 PPO on the same update settings
  (2,048 frames per update, 80 epochs, full batch, clip 0.2); needs ``pip install -e ".[bench]"``;
- ``raw stepping``: gymnasium ``SyncVectorEnv`` with random actions, no learning (the ceiling);

and, as a controlled measurement of the gate alone, the policy forward time of the bare actor
and of the gate on the same observations. Ratios are given of the medians and paired (the
median over rounds of the ratio within a round, robust to the machine's drift between rounds),
with a 95 % percentile-bootstrap interval of the paired median (whole rounds resampled) and each
round's ratio: with 3 to 5 rounds on a machine whose speed moves by ±15 % between runs, the
interval says how much one table can settle.

frames/s counts only the training loop (not imports, not the final evaluation); start-up is
the recipe's time from the process's launch to its first collected batch (the first
``metrics.csv`` row's appearance, less that iteration's update and bookkeeping); peak memory is the largest summed resident set of the contender's process tree; steal is the
share of the machine's CPU time the hypervisor gave to others during each run (``/proc/stat``),
the largest over a contender's rounds: a round with steal ran on less CPU than it was given.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = os.sysconf("SC_PAGE_SIZE")


def tree_rss(root: int) -> int:
    """Resident bytes of ``root`` and all its descendants."""
    parents: dict[int, int] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{entry}/statm") as f:
                rss[int(entry)] = int(f.read().split()[1]) * PAGE
            parents[int(entry)] = int(fields[1])
        except (OSError, IndexError, ValueError):
            continue
    tree, frontier = {root}, [root]
    while frontier:
        pid = frontier.pop()
        for child, parent in parents.items():
            if parent == pid and child not in tree:
                tree.add(child)
                frontier.append(child)
    return sum(rss.get(pid, 0) for pid in tree)


def run_measured(
    cmd: list[str], first_row: Path | None = None
) -> tuple[subprocess.CompletedProcess, int, float]:
    """Runs ``cmd``, polling the memory of its process tree; returns the result, the peak RSS
    and the seconds from the launch until ``first_row`` held a data row (nan without one)."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        launched = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=err, text=True)
        peak, appeared = 0, math.nan
        while proc.poll() is None:
            peak = max(peak, tree_rss(proc.pid))
            waiting = first_row is not None and math.isnan(appeared)
            if waiting and first_row.exists() and first_row.read_text().count("\n") >= 2:
                appeared = time.perf_counter() - launched
            time.sleep(0.02 if waiting else 0.2)
        out.seek(0)
        err.seek(0)
        result = subprocess.CompletedProcess(cmd, proc.returncode, out.read(), err.read())
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{result.stderr[-3000:]}")
    return result, peak, appeared


def cpu_ticks() -> tuple[int, int]:
    """``(steal, total)`` CPU ticks of the machine so far (``/proc/stat``; ``(0, 0)`` elsewhere)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def steal_share(before: tuple[int, int], after: tuple[int, int]) -> float:
    """Per cent of the CPU time between two :func:`cpu_ticks` readings that was stolen."""
    total = after[1] - before[1]
    return 100.0 * (after[0] - before[0]) / total if total > 0 else 0.0


PHASES: dict[str, list[dict[str, float]]] = {}  # recipe contender -> per-run phase medians
STARTUP: dict[str, list[float]] = {}  # recipe contender -> seconds to the first batch, per run


def recipe(
    uncertainty: float, frames: int, workdir: Path, tag: str, *extra: str, name: str = "", seed=0
) -> tuple[float, int]:
    run_dir = workdir / tag
    cmd = [
        sys.executable, "recipes/ppo_ue.py", "experiment=paper", f"ue.uncertainty={uncertainty}",
        f"seed={seed}",
        f"collector.total_frames={frames}", "eval.episodes=1", "eval.max_steps=1",
        f"eval.interval={10**9}", f"checkpoint.interval={10**9}", f"hydra.run.dir={run_dir}",
        *extra,
    ]  # fmt: skip
    _, peak, appeared = run_measured(cmd, first_row=run_dir / "metrics.csv")
    lines = (run_dir / "metrics.csv").read_text().strip().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    first, name = rows[0], name or f"recipe U={uncertainty}"
    STARTUP.setdefault(name, []).append(
        appeared - float(first["time_update"]) - float(first["time_sync"])
    )
    PHASES.setdefault(name, []).append(
        {
            phase: statistics.median(float(r[f"time_{phase}"]) for r in rows[1:] or rows)
            for phase in ("collect", "update", "sync")
        }
    )
    return int(rows[-1]["frames"]) / float(rows[-1]["wall_time"]), peak


def paired_interval(
    ours: list[float], other: list[float], *, level: float = 0.95, draws: int = 4000, seed: int = 0
) -> tuple[float, float]:
    """A percentile bootstrap interval for the median of the per-round ratios ``ours[i] /
    other[i]``, resampling whole rounds (so that each round's shared drift stays paired).
    With one round, the interval is that round's ratio."""
    ratios = [a / b for a, b in zip(ours, other, strict=True)]
    rng = random.Random(seed)
    medians = sorted(statistics.median(rng.choices(ratios, k=len(ratios))) for _ in range(draws))
    tail = (1.0 - level) / 2
    return medians[int(tail * (draws - 1))], medians[int((1.0 - tail) * (draws - 1))]


def contender(which: str, frames: int, n_envs: int, seed: int = 0) -> tuple[float, int]:
    cmd = [
        sys.executable,
        "benchmarks/contenders.py",
        which,
        f"--frames={frames}",
        f"--n-envs={n_envs}",
        f"--seed={seed}",
    ]
    result, peak, _ = run_measured(cmd)
    data = json.loads(result.stdout.strip().splitlines()[-1])
    return data["frames"] / data["seconds"], peak


def machine() -> str:
    import torch

    from recipes.run_io import cpu_model

    gpu = f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ", no GPU"
    return (
        f"{os.cpu_count()} cores ({cpu_model()}){gpu}, Python {platform.python_version()}, "
        f"torch {torch.__version__}"
    )


def commit() -> str:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
            ).stdout.strip()
            or "unknown"
        )
    except OSError:
        return "unknown"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--raw-envs", type=int, default=16)
    parser.add_argument(
        "--sb3-envs", type=int, nargs="+", default=[1, 8], help="SB3 PPO with these n_envs"
    )
    parser.add_argument("--markdown", type=Path, default=None, help="also write the report here")
    parser.add_argument(
        "--compile",
        action="store_true",
        help="also the recipe with compile.loss=true compile.policy=true",
    )
    parser.add_argument(
        "--device", default=None, help="also the recipe with device=DEVICE (e.g. cuda)"
    )
    args = parser.parse_args(argv)

    contenders = {
        "recipe U=0.96": lambda wd, i: recipe(0.96, args.frames, wd, f"u096_{i}", seed=i),
        "recipe U=1.0": lambda wd, i: recipe(1.0, args.frames, wd, f"u100_{i}", seed=i),
    }
    if args.compile:
        compiled = "recipe U=0.96, compiled"
        contenders[compiled] = lambda wd, i: recipe(
            0.96, args.frames, wd, f"u096_compiled_{i}", "compile.loss=true",
            "compile.policy=true", name=compiled, seed=i,
        )  # fmt: skip
    if args.device:
        on_device = f"recipe U=0.96, {args.device}"
        contenders[on_device] = lambda wd, i: recipe(
            0.96, args.frames, wd, f"u096_device_{i}", f"device={args.device}",
            name=on_device, seed=i,
        )  # fmt: skip
    skipped = []
    if importlib.util.find_spec("stable_baselines3") is not None:
        for n in args.sb3_envs:
            contenders[f"SB3 PPO n_envs={n}"] = lambda wd, i, n=n: contender(
                "sb3", args.frames, n, i
            )
    else:
        skipped.append('SB3 PPO (not installed: pip install -e ".[bench]")')
    contenders[f"raw stepping x{args.raw_envs}"] = lambda wd, i: contender(
        "raw", args.frames, args.raw_envs, i
    )

    fps: dict[str, list[float]] = {name: [] for name in contenders}
    peaks: dict[str, int] = dict.fromkeys(contenders, 0)
    steal: dict[str, float] = dict.fromkeys(contenders, 0.0)
    with tempfile.TemporaryDirectory() as workdir:
        for i in range(args.repeats):  # alternate: each round runs every contender once
            order = list(contenders.items())
            for name, run in order if i % 2 == 0 else order[::-1]:
                ticks = cpu_ticks()
                value, peak = run(Path(workdir), i)
                stolen = steal_share(ticks, cpu_ticks())
                fps[name].append(value)
                peaks[name] = max(peaks[name], peak)
                steal[name] = max(steal[name], stolen)
                print(
                    f"round {i + 1}/{args.repeats} {name}: {value:.0f} frames/s "
                    f"(steal {stolen:.1f} %)",
                    file=sys.stderr,
                )

    gate_cost = json.loads(
        run_measured(
            [
                sys.executable,
                "benchmarks/contenders.py",
                "gate",
                f"--frames={args.frames}",
                "--n-envs=16",
            ]
        )[0]
        .stdout.strip()
        .splitlines()[-1]
    )
    med = {name: statistics.median(v) for name, v in fps.items()}
    lines = [
        "| contender | frames/s median | min | max | peak RSS (MiB) | steal (max, %) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, values in fps.items():
        lines.append(
            f"| {name} | {med[name]:.0f} | {min(values):.0f} | {max(values):.0f} "
            f"| {peaks[name] / 2**20:.0f} | {steal[name]:.1f} |"
        )
    ours = med["recipe U=0.96"]
    pairs = [("recipe U=1.0", " (the gate's cost)")]
    for name in med:
        if name.startswith("recipe U=0.96, "):
            pairs.append((name, ""))
    sb3 = [name for name in med if name.startswith("SB3")]
    if sb3:
        pairs.append((max(sb3, key=med.get), " (the better SB3)"))
    pairs.append((next(name for name in med if name.startswith("raw")), " (the ceiling)"))
    lines += [
        "",
        "| ratio | of medians | paired (median of per-round ratios) | 95 % interval of paired "
        "(bootstrap over rounds) | per round |",
        "|---|---:|---:|---:|---|",
    ]
    for other, note in pairs:
        rounds = [a / b for a, b in zip(fps["recipe U=0.96"], fps[other], strict=True)]
        low, high = paired_interval(fps["recipe U=0.96"], fps[other])
        lines.append(
            f"| recipe U=0.96 / {other}{note} | {ours / med[other]:.2f} "
            f"| {statistics.median(rounds):.2f} | {low:.2f}–{high:.2f} "
            f"| {', '.join(f'{r:.2f}' for r in rounds)} |"
        )
    lines.append("")
    lines.append(
        f"1M frames of `experiment=paper` at the median rate: {1e6 / ours / 60:.1f} min of "
        "training loop."
    )
    lines += [
        "",
        "| recipe: start-up, launch to first batch (s) | median | min | max |",
        "|---|---:|---:|---:|",
    ]
    for name, values in STARTUP.items():
        lines.append(
            f"| {name} | {statistics.median(values):.1f} | {min(values):.1f} | {max(values):.1f} |"
        )
    lines.append(
        f"Policy forward per vector step (16 envs, threshold at the median ratio): bare actor "
        f"{gate_cost['bare_us']:.0f} µs, UncertaintyGate {gate_cost['gate_us']:.0f} µs "
        f"({gate_cost['gate_us'] / gate_cost['bare_us']:.2f}x): the gate's own cost, free of "
        "learning dynamics."
    )
    lines += [
        "",
        "| recipe: ms per 2,048-frame iteration (median) | collection | GAE + epochs | rest |",
        "|---|---:|---:|---:|",
    ]
    for name, runs in PHASES.items():
        med_phase = {p: statistics.median(r[p] for r in runs) * 1e3 for p in runs[0]}
        lines.append(
            f"| {name} | {med_phase['collect']:.0f} | {med_phase['update']:.0f} "
            f"| {med_phase['sync']:.0f} |"
        )
    for name in skipped:
        lines.append(f"Skipped: {name}.")
    table = "\n".join(lines)
    print(table)
    if args.markdown:
        command = "python benchmarks/throughput.py " + " ".join(
            argv if argv is not None else sys.argv[1:]
        )
        header = (
            f"Command: `{command.strip()}`  \n"
            f"Commit: `{commit()}`  \n"
            f"Machine: {machine()}  \n"
            f"Frames per contender run: {args.frames}, repeats: {args.repeats}\n\n"
        )
        args.markdown.write_text(header + table + "\n")


if __name__ == "__main__":
    main()
