"""The report command: one entry point for both kinds of sweep.

    python recipes/analysis/report.py results/walker2d-paper/runs-stock --out results/walker2d-paper \\
        --seeds 10 --reference results/walker2d-paper/runs
    python recipes/analysis/report.py results/mujoco-v5/runs --out results/mujoco-v5 \\
        --random results/mujoco-v5/random.csv --seeds 10

A sweep of ``SWEEP_DIR/<run>/`` (one task, U x seeds) gets the sensitivity report
(``sensitivity_report``: the paper's figures and claims); a sweep of ``SWEEP_DIR/<task>/<run>/``
gets the study report (``study_report``: per-task and aggregate statistics). Missing,
unfinished and failed runs are flagged on stderr, never silently dropped.
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

from recipes.analysis.sensitivity_report import reference_section, write_report
from recipes.analysis.study_report import write_study_report
from recipes.analysis.sweep_runs import Run, discover, missing_runs, per_run_table
from recipes.checks import cli


def main(argv: list[str] | None = None) -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="defaults to SWEEP_DIR")
    parser.add_argument("--horizon", type=cli.count, default=None,
                        help="test horizon of the main figure (default: the runs' eval.max_steps)")  # fmt: skip
    parser.add_argument("--extra-horizon", type=cli.count, default=1000)
    parser.add_argument("--level", type=float, default=None,
                        help="training return for 'frames to reach'; default: half the best U's final")  # fmt: skip
    parser.add_argument("--uncertainties", type=float, nargs="*", default=None,
                        help="the expected grid of U (default: those found)")  # fmt: skip
    parser.add_argument("--seeds", type=cli.count, default=None, help="expected seeds 0..N-1")
    parser.add_argument("--reference", type=Path, default=None,
                        help="a sweep of the same experiment to compare with, per U")  # fmt: skip
    parser.add_argument("--tasks", nargs="*", default=None,
                        help="several-task sweeps: the expected task folders (default: those found)")  # fmt: skip
    parser.add_argument("--random", type=Path, default=None,
                        help="several-task sweeps: random_baseline.py's CSV, for normalised scores")  # fmt: skip
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        cli.refuse(f"{args.sweep_dir} is not a directory")
    runs = discover(args.sweep_dir, args.horizon)
    if not runs:
        cli.refuse(f"no run (*/config.yaml or */*/config.yaml) under {args.sweep_dir}")
    args.horizon = args.horizon or Counter(r.horizon for r in runs).most_common(1)[0][0]
    us = args.uncertainties or sorted({r.uncertainty for r in runs})
    seeds = range(args.seeds) if args.seeds else sorted({r.seed for r in runs})
    if any(r.task for r in runs):  # SWEEP_DIR/<task>/<run>/: the several-task study report
        tasks = args.tasks or sorted({r.task for r in runs})
        out = args.out or args.sweep_dir
        out.mkdir(parents=True, exist_ok=True)
        us = sorted(us, reverse=True)  # PPO first
        print(
            write_study_report(
                args.sweep_dir, out, runs, tasks, us, seeds, args.horizon, args.random
            )
        )
        _print_flagged(runs, [])
        return
    missing = missing_runs(runs, us, seeds)
    level = args.level
    complete = [r for r in runs if r.status == "complete"]
    if level is None and complete:
        finals = per_run_table(complete, args.horizon, None, 0.0).groupby("U").train_final.mean()
        level = round(finals.max() / 2 / 50) * 50
    out = args.out or args.sweep_dir
    out.mkdir(parents=True, exist_ok=True)
    path = write_report(args.sweep_dir, out, runs, missing, args.horizon, args.extra_horizon, level)
    if args.reference is not None and complete:
        ref = [r for r in discover(args.reference, args.horizon) if r.status == "complete"]
        if not ref:
            cli.refuse(f"no complete run under {args.reference}")
        section = reference_section(
            per_run_table(complete, args.horizon, args.extra_horizon, level),
            per_run_table(ref, args.horizon, args.extra_horizon, level),
            args.reference,
            args.horizon,
            args.extra_horizon,
        )
        text = path.read_text()
        marker = "## Per run"
        head, sep, tail = text.partition(marker)
        path.write_text(
            head + "\n".join(section) + "\n" + sep + tail if sep else text + "\n".join(section)
        )
    print(path)
    _print_flagged(runs, missing)


def _print_flagged(runs: list[Run], missing) -> None:
    for r in runs:
        if r.status != "complete":
            name = f"{r.task}/{r.path.name}" if r.task else r.path.name
            print(f"flagged: {name}: {r.status} ({'; '.join(r.notes)})", file=sys.stderr)
    for u, s in missing:
        print(f"flagged: U={u:g} seed={s}: missing", file=sys.stderr)


if __name__ == "__main__":
    main()
