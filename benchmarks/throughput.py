"""Training throughput of the recipe against Stable-Baselines3 PPO and raw stepping, on the
standard PPO settings and the paper's, in one command.

    python benchmarks/throughput.py                                   # both settings, 3 rounds
    python benchmarks/throughput.py --settings standard --frames 81920 --repeats 3
    python benchmarks/throughput.py --whole-frames 1000000            # also 3 whole runs each
    python benchmarks/throughput.py --repeats 0 --whole-frames 1000000   # the whole runs alone
    python benchmarks/throughput.py --frames 4096 --repeats 1 --markdown /tmp/perf.md

For each setting (``experiment=standard``: 2,048 frames per update, 10 epochs of 64-sample
minibatches; ``experiment=paper``: 80 full-batch epochs) the contenders are

- the recipe (U = 0.96) in each ``--variants`` of its compile keys: ``eager`` (none),
  ``step`` (``compile.step``: the gradient step), ``step+policy`` (also the
  collector's policy), ``loss+policy`` (the loss module's forward and the policy); the variant
  equal to the experiment's own compile keys is marked ``(default)``, and ratios are taken of
  it (``--skip-default`` leaves it out when it is not listed: ratios then go unreported);
- ``SB3 PPO n_envs=N`` for each ``--sb3-envs`` N: Stable-Baselines3 PPO on the same update
  settings (``benchmarks/contenders.py``); needs ``pip install -e ".[bench]"``;
- ``raw stepping xN``: gymnasium ``SyncVectorEnv`` of the same task with random actions, no
  learning: the ceiling of stepping in one process;
- the floors of the recipe's two phases, each round: collection's, one collector worker's
  share of the batch (``frames_per_batch / workers`` frames) at the raw stepping rate of one
  worker's envs (``envs / workers``; the workers step side by side); the update's, the
  ``benchmarks/update.py --json`` compiled step (``--floor-step eager``: the eager one) over
  ready minibatches, times the steps of an iteration. The phases table sets each phase of the
  default variant against its floor.

Contenders run in fresh processes, ``--repeats`` rounds, round ``i`` with seed ``i`` for all
(a run's cost depends on its trajectory: MuJoCo's step costs more with the walker's contacts),
every other round in the reverse order (a machine that drifts within a round favours no place).

Measured per run: **steady** frames/s, the frames of the iterations after the first
``--warmup`` over their time (a recipe iteration from ``metrics.csv``'s ``wall_time``, an SB3
iteration from rollout start to rollout start); **whole** frames/s, all frames over the
training loop's time (compile included); **start-up**, the recipe's time from the process's
launch to its first collected batch (the first ``metrics.csv`` row's appearance, less that
iteration's update and bookkeeping); **warm-up**, the first ``--warmup`` iterations' time
beyond what the steady rate would take (the compile, mostly); peak memory, the largest summed
resident set of the process tree; steal, the share of the machine's CPU time the hypervisor
gave to others during the run (``/proc/stat``), the largest over the rounds. Ratios are of the
medians and paired (median over rounds of the ratio within a round) with a 95 % percentile
bootstrap interval of the paired median (whole rounds resampled).

``--whole-frames N`` adds, after the rounds, ``--whole-repeats`` runs (seeds 0, 1, ...,
alternating orders) of N frames of every contender but raw stepping per setting, timed from
launch to exit. The recipe's whole runs are the experiment as a user runs it: its evaluations
and checkpoints included (SB3's evaluate nothing). Their table gives the median wall time and
the recipe's time split into collection, GAE, epochs and the rest (start-up, evaluations,
checkpoints, logging), each summed over the run, against the floors of the rounds (when there
were rounds) times the run's iterations.
"""

from __future__ import annotations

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
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from tqdm import tqdm

from recipes.checks import cli

ROOT = Path(__file__).resolve().parents[1]
PAGE = os.sysconf("SC_PAGE_SIZE")
AT_LEAST_0 = cli.integer(0, "an integer >= 0")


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
) -> tuple[subprocess.CompletedProcess, int, float, float]:
    """Runs ``cmd``, polling the memory of its process tree; returns the result, the peak RSS,
    the seconds from the launch until ``first_row`` held a data row (nan without one) and the
    seconds from the launch to the exit."""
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
        elapsed = time.perf_counter() - launched
        out.seek(0)
        err.seek(0)
        result = subprocess.CompletedProcess(cmd, proc.returncode, out.read(), err.read())
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{result.stderr[-3000:]}")
    return result, peak, appeared, elapsed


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


SETTINGS = {  # setting -> (the recipe's experiment, its training horizon, raw-stepping envs)
    "standard": ("standard", 1000, 8),
    "paper": ("paper", 512, 16),
}
COMPILE_KEYS = ("step", "advantage", "policy", "loss")
VARIANTS = {  # the recipe's compile keys set to true; the others false
    "eager": (),
    "step": ("step",),
    "step+policy": ("step", "policy"),
    "loss+policy": ("loss", "policy"),
}


@dataclass
class Run:
    """One contender run's measurements (nan where a contender has none)."""

    steady: float  # frames/s after the warm-up iterations
    whole: float  # frames/s over the whole training loop
    startup: float = math.nan  # s, launch to the first collected batch
    warmup: float = math.nan  # s, the warm-up iterations' time beyond the steady rate
    elapsed: float = math.nan  # s, launch to exit
    peak: int = 0  # bytes
    phases: dict[str, float] = field(default_factory=dict)  # s per iteration, after warm-up
    totals: dict[str, float] = field(default_factory=dict)  # s over all iterations, per phase
    iterations: int = 0


PHASES = ("collect", "advantage", "update", "sync")  # the time_* columns of metrics.csv


def steady_state(frames: list[int], ends: list[float], warmup: int) -> tuple[float, float]:
    """``(steady frames/s, warm-up seconds)`` from the cumulative frames and end times of each
    iteration: the rate over the iterations after the first ``warmup`` (all but the first when
    there are no more), and the first iterations' time beyond that rate."""
    warmup = min(warmup, len(frames) - 1) if len(frames) > 1 else 0
    f0, t0 = (frames[warmup - 1], ends[warmup - 1]) if warmup else (0, 0.0)
    rate = (frames[-1] - f0) / (ends[-1] - t0)
    return rate, t0 - f0 / rate


def experiment_config(experiment: str):
    """The recipe's config of ``experiment`` on this machine."""
    from hydra import compose, initialize_config_dir

    from recipes.runs.cores import register_resolvers

    register_resolvers()
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("config", overrides=[f"experiment={experiment}"])


def default_variant(experiment: str) -> str:
    """The variant whose compile keys are the experiment's own."""
    cfg = experiment_config(experiment)
    on = tuple(key for key in COMPILE_KEYS if cfg.compile[key])
    return next((name for name, keys in VARIANTS.items() if set(keys) == set(on)), "+".join(on))


def recipe(
    experiment: str,
    *overrides: str,
    frames: int,
    workdir: Path,
    tag: str,
    seed=0,
    warmup=10,
    as_shipped=False,
) -> Run:
    """One recipe run of ``frames`` frames in ``workdir / tag_seed_frames``: with one 1-step
    evaluation episode and no checkpoint, or ``as_shipped``, with the experiment's own."""
    run_dir = workdir / f"{tag}_{seed}_{frames}{'_shipped' if as_shipped else ''}"
    light = [
        "eval.episodes=1", "eval.max_steps=1", "eval.final_horizons=[]",
        f"eval.interval={10**9}", f"checkpoint.interval={10**9}",
    ]  # fmt: skip
    cmd = [
        sys.executable, "recipes/ppo_ue.py", f"experiment={experiment}", "ue.uncertainty=0.96",
        f"seed={seed}", f"collector.total_frames={frames}", *([] if as_shipped else light),
        f"hydra.run.dir={run_dir}", *overrides,
    ]  # fmt: skip
    _, peak, appeared, elapsed = run_measured(cmd, first_row=run_dir / "metrics.csv")
    lines = (run_dir / "metrics.csv").read_text().strip().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    steady, warm = steady_state(
        [int(r["frames"]) for r in rows], [float(r["wall_time"]) for r in rows], warmup
    )
    first = rows[0]
    times = {phase: [float(r[f"time_{phase}"]) for r in rows] for phase in PHASES}
    return Run(
        steady=steady,
        whole=int(rows[-1]["frames"]) / float(rows[-1]["wall_time"]),
        startup=appeared - float(first["time_update"]) - float(first["time_sync"]),
        warmup=warm,
        elapsed=elapsed,
        peak=peak,
        phases={phase: statistics.median(t[warmup:] or t) for phase, t in times.items()},
        totals={phase: sum(t) for phase, t in times.items()},
        iterations=len(rows),
    )


def contender(
    which: str,
    n_envs: int,
    horizon: int,
    *extra: str,
    frames: int,
    workdir: Path,
    seed=0,
    warmup=10,
) -> Run:
    """One run of ``benchmarks/contenders.py which``."""
    cmd = [
        sys.executable, "benchmarks/contenders.py", which, f"--frames={frames}",
        f"--n-envs={n_envs}", f"--horizon={horizon}", f"--seed={seed}", *extra,
    ]  # fmt: skip
    result, peak, _, elapsed = run_measured(cmd)
    data = json.loads(result.stdout.strip().splitlines()[-1])
    whole = data["frames"] / data["seconds"]
    steady, warm = whole, math.nan
    if "iteration_starts" in data:
        ends = data["iteration_starts"][1:]
        per = data["frames"] / len(ends)
        steady, warm = steady_state([round(per * (i + 1)) for i in range(len(ends))], ends, warmup)
    return Run(steady=steady, whole=whole, warmup=warm, elapsed=elapsed, peak=peak)


def update_floor(
    setting: str, threads: int, step: str = "compiled", updates: int = 3
) -> dict[str, float]:
    """``benchmarks/update.py --json``: the step (compiled, or ``eager``) over ready
    minibatches and the recipe loop, ms per update, in a fresh process."""
    cmd = [sys.executable, "benchmarks/update.py", f"--setting={setting}", "--json",
           f"--updates={updates}", f"--threads={threads}", *(["--eager"] if step == "eager" else [])]  # fmt: skip
    return json.loads(run_measured(cmd)[0].stdout.strip().splitlines()[-1])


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


def machine() -> str:
    import torch

    from recipes.runs.files import cpu_model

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


def ratio_rows(values: dict[str, list[float]], ours: str, others: list[tuple[str, str]]):
    med = {name: statistics.median(v) for name, v in values.items()}
    lines = []
    for other, note in others:
        rounds = [a / b for a, b in zip(values[ours], values[other], strict=True)]
        low, high = paired_interval(values[ours], values[other])
        lines.append(
            f"| {ours} / {other}{note} | {med[ours] / med[other]:.2f} "
            f"| {statistics.median(rounds):.2f} | {low:.2f}–{high:.2f} "
            f"| {', '.join(f'{r:.2f}' for r in rounds)} |"
        )
    return lines


def fmt(value: float, digits: int = 0) -> str:
    return "–" if math.isnan(value) else f"{value:,.{digits}f}"


def report(setting: str, runs: dict[str, list[Run]], default: str, whole: dict[str, list[Run]]):
    """The markdown tables of one setting: the rounds' (when there were rounds), the whole runs'
    (when there were whole runs)."""
    experiment, horizon, _ = SETTINGS[setting]
    lines = [f"### `experiment={experiment}` (Walker2d-v5, training horizon {horizon})"]
    if any(runs.values()):
        lines += rounds_tables(setting, runs, default)
    if whole:
        lines += whole_run_table(setting, whole)
    return lines


def whole_run_table(setting: str, whole: dict[str, list[Run]]) -> list[str]:
    """Each contender's whole runs: the median wall time, each run's, the ratio to the faster
    SB3; then each recipe's phases summed over its run (medians over the runs) against the
    rounds' floors times its iterations."""
    elapsed = {name: statistics.median(r.elapsed for r in rs) for name, rs in whole.items()}
    best = min((n for n in whole if n.startswith("SB3")), key=elapsed.get, default=None)
    lines = [
        "",
        "| whole run, launch to exit | frames | wall time (min, median) | runs (s) "
        "| ratio to the better SB3 |",
        "|---|---:|---:|---|---:|",
    ]
    for name, rs in whole.items():
        rel = f"{elapsed[name] / elapsed[best]:.2f}" if best else "–"
        each = ", ".join(f"{r.elapsed:.0f}" for r in rs)
        lines.append(
            f"| {name} | {WHOLE_FRAMES[0]:,} | {elapsed[name] / 60:.1f} | {each} | {rel} |"
        )
    floors = FLOORS.get(setting, {})
    for name, rs in whole.items():
        if not rs[0].totals:
            continue

        def med(value, rs: list[Run] = rs) -> float:
            return statistics.median(value(r) for r in rs)

        iterations = rs[0].iterations
        parts = {
            "collection": (med(lambda r: r.totals["collect"]), floors.get("collect")),
            "GAE": (med(lambda r: r.totals["advantage"]), None),
            "epochs": (
                med(lambda r: r.totals["update"] - r.totals["advantage"]),
                floors.get("step"),
            ),
            "the rest (start-up, evaluations, checkpoints)": (
                med(lambda r: r.elapsed - sum(r.totals.values())),
                None,
            ),
        }
        lines += [
            "",
            f"| {name}, whole run: s over its {iterations} iterations (median of runs) "
            "| recipe | floor | ratio |",
            "|---|---:|---:|---:|",
        ]
        floor_sum = 0.0
        for part, (seconds, per_iteration) in parts.items():
            if per_iteration:
                floor = iterations * statistics.median(per_iteration)
                floor_sum += floor
                lines.append(f"| {part} | {seconds:.0f} | {floor:.0f} | {seconds / floor:.2f} |")
            else:
                lines.append(f"| {part} | {seconds:.0f} | – | – |")
        if floor_sum:
            lines.append(
                f"| launch to exit | {elapsed[name]:.0f} | {floor_sum:.0f} "
                f"| {elapsed[name] / floor_sum:.2f} |"
            )
    return lines


def rounds_tables(setting: str, runs: dict[str, list[Run]], default: str) -> list[str]:
    """The rounds' tables of one setting: per contender, the steady ratios, the phases."""
    steady = {name: [r.steady for r in rs] for name, rs in runs.items()}
    lines = [
        "",
        "| contender | steady frames/s (median) | min | max | whole-loop frames/s "
        "| start-up (s) | warm-up (s) | peak RSS (MiB) | steal (max, %) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, rs in runs.items():

        def med(attr: str, rs: list[Run] = rs) -> float:
            return statistics.median(getattr(r, attr) for r in rs)

        lines.append(
            f"| {name} | {fmt(med('steady'))} | {fmt(min(steady[name]))} "
            f"| {fmt(max(steady[name]))} | {fmt(med('whole'))} | {fmt(med('startup'), 1)} "
            f"| {fmt(med('warmup'), 1)} | {max(r.peak for r in rs) / 2**20:,.0f} "
            f"| {max(STEAL[setting, name]):.1f} |"
        )
    ours = f"recipe {default} (default)"
    sb3 = [name for name in runs if name.startswith("SB3")]
    others = [(n, "") for n in runs if n.startswith("recipe") and n != ours]
    if sb3:
        others.append((max(sb3, key=lambda n: statistics.median(steady[n])), " (the better SB3)"))
    others += [(n, " (the ceiling)") for n in runs if n.startswith("raw")]
    ratios = ratio_rows(steady, ours, others) if ours in runs else []
    lines += [
        "",
        "| steady-state ratio | of medians | paired | 95 % interval of paired | per round |",
        "|---|---:|---:|---:|---|",
        *ratios,
        "",
        "| recipe: s per 2,048-frame iteration after warm-up (median) | collection "
        "| GAE | epochs | rest |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, rs in runs.items():
        if rs[0].phases:
            ph = {p: statistics.median(r.phases[p] for r in rs) for p in rs[0].phases}
            lines.append(
                f"| {name} | {ph['collect']:.3f} | {ph['advantage']:.3f} "
                f"| {ph['update'] - ph['advantage']:.3f} | {ph['sync']:.3f} |"
            )
    judged = ours if ours in runs else next((n for n in runs if n.startswith("recipe")), None)
    if judged is not None and FLOORS.get(setting, {}).get("step"):
        lines += floors_table(setting, judged, runs[judged])
    return lines


def floors_table(setting: str, name: str, ours: list[Run]) -> list[str]:
    """One variant's (the default's, when it ran) collection and epochs per iteration against
    their floors."""
    floors = FLOORS[setting]
    collect = statistics.median(r.phases["collect"] for r in ours)
    epochs = statistics.median(r.phases["update"] - r.phases["advantage"] for r in ours)
    floor_collect = statistics.median(floors["collect"])
    floor_epochs = statistics.median(floors["step"])
    loop, step = statistics.median(floors["loop"]), statistics.median(floors["step"])
    return [
        "",
        f"| {name}: s per iteration (median of rounds) | recipe | floor | ratio | target |",
        "|---|---:|---:|---:|---:|",
        f"| collection (both workers, with the scheduler) | {collect:.3f} | {floor_collect:.3f} "
        f"| {collect / floor_collect:.2f} | ≤ 1.5 |",
        f"| epochs (in the run) | {epochs:.3f} | {floor_epochs:.3f} "
        f"| {epochs / floor_epochs:.2f} | ≤ 1.15 |",
        f"| epochs (benchmarks/update.py's recipe loop) | {loop:.3f} | {step:.3f} "
        f"| {loop / step:.2f} | ≤ 1.15 |",
        "",
        f"Floors: collection, one worker's {floors['frames']:,} frames at the raw stepping rate "
        f"of its {floors['envs']} envs; epochs, the {floors['step_kind']} step over ready minibatches "
        f"(`benchmarks/update.py --json`), {floors['steps']} steps"
        + (", its guards narrowed as a run's are." if floors.get("narrowed_guards") else "."),
    ]


STEAL: dict[tuple[str, str], list[float]] = {}
FLOORS: dict[str, dict] = {}
WHOLE_FRAMES: list[int] = [0]


def run_setting(setting: str, args, workdir: Path, has_sb3: bool, bar: tqdm) -> list[str]:
    """The rounds (and whole runs) of one setting, counted on ``bar`` (one step a process
    started); its report's lines."""
    experiment, horizon, raw_envs = SETTINGS[setting]
    default = default_variant(experiment)
    cfg = experiment_config(experiment)
    workers = int(cfg.collector.workers)
    per_worker = int(cfg.collector.envs) // workers
    contenders = {}
    listed = args.variants if args.skip_default else [default, *args.variants]
    for variant in dict.fromkeys(listed):
        keys = VARIANTS.get(variant, ())
        # every compile key set; a default that is no listed variant keeps the experiment's
        overrides = [f"compile.{k}={str(k in keys).lower()}" for k in COMPILE_KEYS]
        if variant not in VARIANTS:
            overrides = []
        name = f"recipe {variant}" + (" (default)" if variant == default else "")
        contenders[name] = partial(
            recipe, experiment, *overrides, tag=f"{setting}_{variant}", warmup=args.warmup
        )
    if args.device:
        contenders[f"recipe {default}, device={args.device}"] = partial(
            recipe, experiment, f"device={args.device}", tag=f"{setting}_device",
            warmup=args.warmup,
        )  # fmt: skip
    for n in args.sb3_envs if has_sb3 else ():
        contenders[f"SB3 PPO n_envs={n}"] = partial(
            contender, "sb3", n, horizon, f"--setting={setting}", warmup=args.warmup
        )
    raw = args.raw_envs or raw_envs
    contenders[f"raw stepping x{raw}"] = partial(contender, "raw", raw, horizon)

    runs: dict[str, list[Run]] = {name: [] for name in contenders}
    frames_per_worker = int(cfg.collector.frames_per_batch) // workers
    floors = FLOORS[setting] = {"collect": [], "step": [], "loop": [], "frames": frames_per_worker,
                                "envs": per_worker, "step_kind": args.floor_step}  # fmt: skip
    entrants = [(n, r) for n, r in contenders.items() if not n.startswith("raw")]
    whole_rounds = args.whole_repeats if args.whole_frames else 0
    # every process this setting starts: the rounds' contenders and their two floors, the whole runs
    bar.total += args.repeats * (len(contenders) + 2) + whole_rounds * len(entrants)
    bar.refresh()
    for i in range(args.repeats):
        order = list(contenders.items())
        for name, run in order if i % 2 == 0 else order[::-1]:
            bar.set_description(f"{setting} round {i + 1}/{args.repeats}: {name}")
            ticks = cpu_ticks()
            result = run(frames=args.frames, workdir=workdir, seed=i)
            STEAL.setdefault((setting, name), []).append(steal_share(ticks, cpu_ticks()))
            runs[name].append(result)
            bar.update()
            bar.write(
                f"{setting} round {i + 1}/{args.repeats} {name}: {result.steady:.0f} frames/s "
                f"steady, {result.whole:.0f} whole",
                file=sys.stderr,
            )
        # the round's floors: one worker's stepping, the compiled step
        bar.set_description(f"{setting} round {i + 1}/{args.repeats}: the floors")
        one_worker = contender("raw", per_worker, horizon, frames=args.frames // workers,
                               workdir=workdir, seed=i)  # fmt: skip
        bar.update()
        floors["collect"].append(frames_per_worker / one_worker.steady)
        both = update_floor(setting, int(cfg.threads.train), args.floor_step, args.floor_updates)
        bar.update()
        floors["step"].append(both["step_ms"] / 1e3)
        floors["loop"].append(both["loop_ms"] / 1e3)
        floors["steps"] = both["steps"]
        floors["narrowed_guards"] = both.get("narrowed_guards", False)
    whole: dict[str, list[Run]] = {}
    for i in range(whole_rounds):
        for name, run in entrants if i % 2 == 0 else entrants[::-1]:
            bar.set_description(f"{setting} whole run {i + 1}/{args.whole_repeats}: {name}")
            if name.startswith("recipe"):
                run = partial(run, as_shipped=True)
            result = run(frames=args.whole_frames, workdir=workdir, seed=i)
            whole.setdefault(name, []).append(result)
            bar.update()
            bar.write(f"{setting} whole run {i + 1}/{args.whole_repeats} {name}: "
                      f"{result.elapsed:.0f} s", file=sys.stderr)  # fmt: skip
    return report(setting, runs, default, whole)


def main(argv: list[str] | None = None) -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--settings", nargs="+", choices=sorted(SETTINGS), default=["standard", "paper"]
    )
    parser.add_argument(
        "--frames", type=cli.count, default=81_920, help="frames per run of the rounds"
    )
    parser.add_argument("--repeats", type=AT_LEAST_0, default=3, help="rounds (0: whole runs only)")
    parser.add_argument(
        "--warmup", type=AT_LEAST_0, default=10, help="iterations before the steady state"
    )
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument(
        "--sb3-envs", type=cli.count, nargs="*", default=[1, 8], help="none: no SB3"
    )
    parser.add_argument("--raw-envs", type=cli.count, default=None, help="default: the setting's")
    parser.add_argument(
        "--whole-frames", type=AT_LEAST_0, default=0, help="also whole runs of N frames"
    )
    parser.add_argument(
        "--whole-repeats", type=cli.count, default=3, help="whole runs of each contender"
    )
    parser.add_argument(
        "--device", type=cli.device, default=None, help="also the default with device=DEVICE"
    )
    parser.add_argument("--markdown", type=Path, default=None, help="also write the report here")
    parser.add_argument(
        "--skip-default", action="store_true", help="only the listed variants, not the default"
    )
    parser.add_argument(
        "--floor-step", choices=["compiled", "eager"], default="compiled",
        help="the update floor's step (eager: a machine without a C++ compiler)",
    )  # fmt: skip
    parser.add_argument(
        "--floor-updates",
        type=cli.count,
        default=3,
        help="timed updates of the update floor, each round",
    )
    parser.add_argument(
        "--gate-frames", type=cli.count, default=20_000, help="frames of the policy-forward timing"
    )
    args = parser.parse_args(argv)
    if args.repeats == 0 and not args.whole_frames:
        parser.error("--repeats must be >= 1, or 0 with --whole-frames N (the whole runs alone)")
    has_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    WHOLE_FRAMES[0] = args.whole_frames

    out = []
    with (
        tempfile.TemporaryDirectory() as workdir,
        tqdm(total=0, unit="run", dynamic_ncols=True, delay=1) as bar,  # shown once sized
    ):
        for setting in args.settings:
            out += [*run_setting(setting, args, Path(workdir), has_sb3, bar), ""]

    gate_cost = json.loads(
        run_measured(
            [
                sys.executable,
                "benchmarks/contenders.py",
                "gate",
                f"--frames={args.gate_frames}",
                "--n-envs=16",
            ]
        )[0]
        .stdout.strip()
        .splitlines()[-1]
    )
    out.append(
        f"Policy forward per vector step (16 envs, threshold at the median ratio): bare actor "
        f"{gate_cost['bare_us']:.0f} µs, UncertaintyGate {gate_cost['gate_us']:.0f} µs "
        f"({gate_cost['gate_us'] / gate_cost['bare_us']:.2f}x)."
    )
    if not has_sb3:
        out.append('Skipped: SB3 PPO (not installed: pip install -e ".[bench]").')
    table = "\n".join(out)
    print(table)
    if args.markdown:
        command = "python benchmarks/throughput.py " + " ".join(
            argv if argv is not None else sys.argv[1:]
        )
        header = (
            f"Command: `{command.strip()}`  \n"
            f"Commit: `{commit()}`  \n"
            f"Machine: {machine()}  \n"
            f"Frames per run: {args.frames:,}, rounds: {args.repeats}, warm-up iterations: "
            f"{args.warmup}\n\n"
        )
        args.markdown.write_text(header + table + "\n")
    print(
        f"report: {args.markdown}"
        if args.markdown
        else "report: above (--markdown FILE also writes it, with the command, commit and machine)"
    )


if __name__ == "__main__":
    main()
