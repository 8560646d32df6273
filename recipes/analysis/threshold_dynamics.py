"""The threshold's dynamics in a set of runs: how PU, the fraction of each batch that explored,
moves from batch to batch around the U it aims at.

    python recipes/analysis/threshold_dynamics.py results/walker2d-paper/runs-stock \\
        --out results/walker2d-paper
    python recipes/analysis/threshold_dynamics.py results/mujoco-v5/runs --out results/mujoco-v5
    python recipes/analysis/threshold_dynamics.py results/vmas/runs --out results/vmas

τ_{k+1} is ranked from batch k's ratios and gates batch k+1 (docs/algorithm.md, rules 4 and 6),
so PU_{k+1} hits U only when batch k+1's ratios are spread like batch k's. Per run, over the
second half of its iterations: PU's lag-1 autocorrelation (negative: a batch that explored more
than U is followed by one that explored less), its standard deviation, the mean absolute change
from one batch to the next, and the share of batches within ``--band`` of U. Per task and U, the
medians over seeds; runs of U = 1 (PU is 1 in every batch) are left out. Writes
``OUT/THRESHOLD_DYNAMICS.md`` and ``OUT/threshold_dynamics.png`` / ``.pdf``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from recipes.analysis.sweep_runs import SKIP_PU, Run, discover, label, save_figure  # noqa: E402
from recipes.checks import cli

BAND = 0.05  # |PU - U| a batch counts as on target within
TRACE = 40  # iterations of the figure's PU traces


def run_dynamics(run: Run, band: float = BAND) -> dict[str, float]:
    """The PU statistics of one run's second half (the iterations past ``SKIP_PU`` split in
    two, the later half kept)."""
    pu = run.metrics.posterior_uncertainty.iloc[SKIP_PU:].reset_index(drop=True)
    half = pu.iloc[len(pu) // 2 :].reset_index(drop=True)
    return {
        "task": run.task or run.env,
        "U": run.uncertainty,
        "seed": run.seed,
        "batches": len(half),
        "pu_mean": float(half.mean()),
        "pu_std": float(half.std()),
        "lag1_autocorrelation": float(half.autocorr(lag=1)) if len(half) > 2 else np.nan,
        "mean_abs_change": float(half.diff().abs().mean()),
        "within_band": float(((half - run.uncertainty).abs() <= band).mean()),
    }


def dynamics_table(runs: list[Run], band: float = BAND) -> pd.DataFrame:
    """One row per run with metrics and U < 1."""
    rows = [run_dynamics(r, band) for r in runs if r.metrics is not None and r.uncertainty < 1]
    return pd.DataFrame(rows)


def dynamics_section(table: pd.DataFrame, band: float = BAND) -> list[str]:
    """The report's markdown: per task and U, the medians over seeds."""
    lines = [
        "## The threshold's dynamics",
        "",
        "Per run, the second half of its iterations: PU's lag-1 autocorrelation (negative: PU "
        "alternates above and below U from one batch to the next), its standard deviation, the "
        "mean absolute change from one batch to the next, and the share of batches with "
        f"|PU − U| ≤ {band:g}; each cell the median over the task's seeds at that U "
        "(range over seeds in brackets for the autocorrelation).",
        "",
        "| task | U | runs | lag-1 autocorrelation of PU | PU std | mean abs change | "
        f"within ±{band:g} of U | mean PU |",
        "|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    for (task, u), group in table.groupby(["task", "U"], sort=True):
        ac = group.lag1_autocorrelation
        lines.append(
            f"| {task} | {u:g} | {len(group)} | {ac.median():+.2f} [{ac.min():+.2f}, "
            f"{ac.max():+.2f}] | {group.pu_std.median():.3f} | "
            f"{group.mean_abs_change.median():.3f} | {group.within_band.median():.2f} | "
            f"{group.pu_mean.median():.3f} |"
        )
    return lines


def plot_dynamics(runs: list[Run], table: pd.DataFrame, out: Path) -> None:
    """Per task: PU per batch of the lowest seed at each U over its last ``TRACE`` iterations
    (left) and each run's lag-1 autocorrelation against U (right)."""
    tasks = sorted(table.task.unique())
    fig, axes = plt.subplots(len(tasks), 2, figsize=(11, 3.2 * len(tasks)), squeeze=False)
    for (trace, scatter), task in zip(axes, tasks):
        mine = [r for r in runs if (r.task or r.env) == task and r.metrics is not None]
        for i, u in enumerate(sorted({r.uncertainty for r in mine if r.uncertainty < 1})):
            run = min((r for r in mine if r.uncertainty == u), key=lambda r: r.seed)
            last = run.metrics.iloc[-TRACE:]  # a window in which batch-to-batch moves show
            trace.plot(last.iteration, last.posterior_uncertainty, lw=0.9, marker=".", ms=3,
                       color=f"C{i}", label=f"{label(u)}, seed {run.seed}")  # fmt: skip
            trace.axhline(u, color=f"C{i}", ls="--", lw=0.8)
        trace.set_title(f"{task}: PU per batch, the last {TRACE} (dashed: U)")
        trace.set_xlabel("iteration")
        trace.set_ylabel("PU")
        trace.legend(fontsize=7, loc="lower left")
        rows = table[table.task == task]
        scatter.scatter(rows.U, rows.lag1_autocorrelation, s=14, alpha=0.7)
        medians = rows.groupby("U").lag1_autocorrelation.median()
        scatter.plot(medians.index, medians.values, "k_", ms=18, mew=2, label="median")
        scatter.axhline(0, color="grey", lw=0.8)
        scatter.set_title(f"{task}: lag-1 autocorrelation of PU, per run")
        scatter.set_xlabel("U")
        scatter.legend(fontsize=7)
    save_figure(fig, out, "threshold_dynamics")


def write_dynamics(sweep_dir: Path, out: Path, band: float = BAND) -> Path:
    """``out/THRESHOLD_DYNAMICS.md`` and its figure for the runs under ``sweep_dir``."""
    runs = [r for r in discover(sweep_dir) if r.status == "complete"]
    table = dynamics_table(runs, band)
    if table.empty:
        raise ValueError(f"no complete run with U < 1 under {sweep_dir}")
    out.mkdir(parents=True, exist_ok=True)
    plot_dynamics(runs, table, out)
    command = f"python recipes/analysis/threshold_dynamics.py {sweep_dir} --out {out}"
    if band != BAND:
        command += f" --band {band:g}"
    text = [
        f"# The threshold's dynamics: {sweep_dir}",
        "",
        f"`{command}`, from the {len(table)} complete runs with U < 1.",
        "",
        *dynamics_section(table, band),
        "",
        "![PU per batch and its autocorrelation](threshold_dynamics.png)",
        "",
    ]
    path = out / "THRESHOLD_DYNAMICS.md"
    path.write_text("\n".join(text))
    return path


def main(argv: list[str] | None = None) -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="defaults to SWEEP_DIR")
    parser.add_argument("--band", type=float, default=BAND, help="|PU - U| counted on target")
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        cli.refuse(f"{args.sweep_dir} is not a directory")
    try:
        path = write_dynamics(args.sweep_dir, args.out or args.sweep_dir, args.band)
    except ValueError as err:
        cli.refuse(str(err))
    print(f"threshold dynamics: {path} (figure: {path.with_name('threshold_dynamics.png')})")


if __name__ == "__main__":
    main()
