"""A sweep's run directories: discovery, status, the per-run table, and writing figures.

A sweep holds one run per directory, ``SWEEP_DIR/<run>/`` (one task) or
``SWEEP_DIR/<task>/<run>/`` (several tasks). Each has the ``config.yaml`` the recipe saved,
``metrics.csv`` (one row per iteration), ``test.csv`` (one row per evaluation) and
``provenance.csv`` (one row per start); a failed run also has ``FAILED``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

SMOOTH = 10  # iterations in the rolling mean of training curves
SKIP_PU = 2  # iterations 0 and 1 run at tau = 0 by construction (docs/algorithm.md, rule 6)


@dataclass
class Run:
    path: Path
    uncertainty: float
    seed: int
    status: str  # complete | unfinished | failed
    total_frames: int
    task: str = ""  # the task folder of a several-task sweep ("" for one task)
    env: str = ""  # the run's env.name
    horizon: int = 2048  # the run's test horizon (eval.max_steps)
    window: int = 1  # the run's ue.window (1, the paper's rule, for a run saved before it)
    frames: int = 0
    metrics: pd.DataFrame | None = None
    tests: pd.DataFrame | None = None
    notes: list[str] = field(default_factory=list)


def label(u: float) -> str:
    return "PPO (U=1)" if u == 1.0 else f"U={u:g}"


def discover(sweep_dir: Path, horizon: int | None = None) -> list[Run]:
    """Every run under ``sweep_dir`` (``<run>/`` or ``<task>/<run>/``), with its status:
    complete when it reached its total frames and has a final test at ``horizon`` (by default
    the run's own ``eval.max_steps``)."""
    runs = []
    found = sorted(sweep_dir.glob("*/config.yaml")) + sorted(sweep_dir.glob("*/*/config.yaml"))
    for config_path in found:
        path = config_path.parent
        cfg = OmegaConf.load(config_path)
        run = Run(
            path=path,
            uncertainty=float(cfg.ue.uncertainty),
            seed=int(cfg.seed),
            status="unfinished",
            total_frames=int(cfg.collector.total_frames),
            task=path.parent.name if path.parent != sweep_dir else "",
            env=str(OmegaConf.select(cfg, "env.name", default="")),
            horizon=int(horizon or OmegaConf.select(cfg, "eval.max_steps", default=2048)),
            window=int(OmegaConf.select(cfg, "ue.window", default=1)),
        )
        if (path / "metrics.csv").exists() and (path / "metrics.csv").stat().st_size:
            run.metrics = pd.read_csv(path / "metrics.csv")
            run.frames = int(run.metrics.frames.max()) if len(run.metrics) else 0
        if (path / "test.csv").exists() and (path / "test.csv").stat().st_size:
            run.tests = pd.read_csv(path / "test.csv")
        if (path / "FAILED").exists():
            run.status = "failed"
            run.notes.append((path / "FAILED").read_text().strip().splitlines()[0][:200])
        elif run.frames >= run.total_frames and final_test(run, run.horizon) is not None:
            run.status = "complete"
        else:
            run.notes.append(f"{run.frames} of {run.total_frames} frames")
        runs.append(run)
    return runs


def final_test(run: Run, horizon: int) -> float | None:
    if run.tests is None:
        return None
    rows = run.tests[(run.tests.horizon == horizon) & (run.tests.frames >= run.total_frames)]
    return None if rows.empty else float(rows.test_return_mean.iloc[-1])


def missing_runs(runs: list[Run], uncertainties, seeds) -> list[tuple[float, int]]:
    present = {(r.uncertainty, r.seed) for r in runs}
    return [(u, s) for u, s in itertools.product(uncertainties, seeds) if (u, s) not in present]


def missing_rows(missing: list[tuple[float, int]]) -> list[tuple[float, str, str]]:
    """Missing runs as (U, seed label, note) rows, consecutive seeds of one U in one row."""
    rows = []
    for u, group in itertools.groupby(sorted(missing), key=lambda m: m[0]):
        seeds = [s for _, s in group]
        # a run of consecutive seeds keeps seed - position constant
        for _, stretch in itertools.groupby(enumerate(seeds), key=lambda t: t[1] - t[0]):
            stretch = [s for _, s in stretch]
            first, last = stretch[0], stretch[-1]
            if first == last:
                rows.append((u, f"seed={first}", ""))
            else:
                rows.append((u, f"seeds={first}–{last}", f" ({last - first + 1} runs)"))
    return rows


def smoothed_train(run: Run) -> pd.Series:
    return run.metrics.train_return.rolling(SMOOTH, min_periods=1).mean()


def frames_to_level(run: Run, level: float) -> float:
    reached = run.metrics.frames[smoothed_train(run) >= level]
    return float(reached.iloc[0]) if len(reached) else math.inf


def per_run_table(
    runs: list[Run], horizon: int, extra_horizon: int | None, level: float
) -> pd.DataFrame:
    rows = []
    for r in runs:
        m = r.metrics
        starts = _provenance(r.path)
        rows.append(
            ({"task": r.task, "env": r.env} if r.task else {})
            | {
                "U": r.uncertainty,
                "seed": r.seed,
                "test": final_test(r, horizon),
                "test_extra": final_test(r, extra_horizon) if extra_horizon else None,
                "train_final": float(m.train_return.tail(SMOOTH).mean()),
                "frames_to_level": frames_to_level(r, level),
                "pu": float(m.posterior_uncertainty.iloc[SKIP_PU:].mean()),
                "wall_min": float(m.wall_time.iloc[-1]) / 60 if "wall_time" in m else math.nan,
                "commits": _commits(starts),
                "cpus": _distinct(starts, "cpu", "; "),
            }
        )
    return pd.DataFrame(rows)


def _provenance(path: Path) -> pd.DataFrame:
    """The recipe's provenance.csv, one row per start of the run (empty without one)."""
    try:
        return pd.read_csv(path / "provenance.csv", dtype=str)
    except (OSError, pd.errors.EmptyDataError):
        return pd.DataFrame()


def _distinct(starts: pd.DataFrame, column: str, sep: str) -> str:
    """The distinct values of a provenance column, in order of the run's starts ('' without
    the column)."""
    return sep.join(dict.fromkeys(starts.get(column, pd.Series(dtype=str)).dropna()))


def _commits(starts: pd.DataFrame) -> str:
    """The code a run ran on: ``commit`` of its provenance.csv. Files written before the
    recipe recorded the loaded code (they have no ``head`` column) held the checkout's commit
    at each start instead: those come back as ``head:<commit>``."""
    commits = _distinct(starts, "commit", " ")
    if not commits or "head" in starts:
        return commits
    return " ".join(f"head:{c}" for c in commits.split())


def fmt(x: float, digits: int = 0) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:,.{digits}f}"


def per_run_section(table: pd.DataFrame, horizon: int, extra: int | None) -> list[str]:
    """One row per complete run: its numbers, training wall time and the commits it ran on."""
    extra_col = extra and table.test_extra.notna().any()
    head = f"| run | test return (h {horizon}) |" + (f" h {extra} |" if extra_col else "")
    lines = [
        "",
        "## Per run",
        "",
        head + " final training return | PU | training wall time (min) | commits | CPU |",
        "|---|---:|" + ("---:|" if extra_col else "") + "---:|---:|---:|---|---|",
    ]
    order = ["task", "U", "seed"] if "task" in table else ["U", "seed"]
    for row in table.sort_values(order).itertuples():
        name = (
            f"{row.task} U={row.U:g} seed={row.seed}"
            if "task" in table
            else f"U={row.U:g} seed={row.seed}"
        )
        cells = [name, fmt(row.test, 1)]
        if extra_col:
            cells.append(fmt(row.test_extra, 1))
        cells += [fmt(row.train_final, 1), f"{row.pu:.3f}", fmt(row.wall_min, 1)]
        commits = [c.split(":", 1) if ":" in c else ("", c) for c in row.commits.split()]
        cells.append(" ".join(f"{kind} `{c}`".strip() for kind, c in commits) or "—")
        cells.append(row.cpus or "—")
        lines.append("| " + " | ".join(cells) + " |")
    if "head:" in " ".join(table.commits):
        lines += [
            "",
            "`head X`: a provenance.csv from before the recipe recorded the code it loaded; X is "
            "the checkout's commit at the run's start, which a sweep's long-lived worker need "
            "not have been running (`+dirty` there can come from modified result files).",
        ]
    return lines


def save_figure(fig, out: Path, name: str) -> None:
    """``out/name.png`` and ``out/name.pdf``, the same bytes for the same figure (no dates)."""
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=130)
    fig.savefig(out / f"{name}.pdf", metadata={"CreationDate": None, "ModDate": None})
    plt.close(fig)
