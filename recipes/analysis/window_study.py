"""The threshold-with-memory study: does ranking τ over the last W batches (``ue.window``,
docs/algorithm.md rule 15) remove PU's batch-to-batch alternation, and does it change the final
test return, against the paper's rule (window 1) and against PPO?

    python recipes/ppo_ue.py -m experiment=window_sweep          # the runs (resumable)
    python recipes/analysis/window_study.py results/window-walker2d/runs \\
        --baseline results/mujoco-v5/runs/walker2d --out results/window-walker2d

The runs under ``RUNS`` and ``--baseline`` are grouped by (U, window), the window from each run's
``config.yaml`` (1 where it has none: ``sweep_runs.discover``); one task. Per group, from the complete runs:

- **dynamics** (the second half of each run, as ``threshold_dynamics.py`` computes them): PU's
  lag-1 autocorrelation and the share of batches with |PU − U| ≤ ``--band``, the mean over seeds
  with a 95 % bootstrap interval. The alternation counts as removed when the interval of the
  mean autocorrelation lies inside ±``--near-zero``, as alternating when it lies below 0, as
  persistent when above 0 (PU then drifts over batches instead of swinging), and as reduced
  when the interval of its difference to window 1 lies above 0;
- **return**: the final test return's IQM with a 95 % bootstrap interval, and the probability
  of improvement of each windowed group over window 1 and over PPO (U = 1) with its interval
  and the exact rank test (verdicts as in ``report.py``: both must agree at 95 %).

Writes ``OUT/WINDOW_STUDY.md``, ``OUT/window_study.png`` / ``.pdf`` and ``OUT/per_run.csv``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from recipes.analysis import stats  # noqa: E402
from recipes.analysis.sweep_runs import Run, discover, final_test, save_figure  # noqa: E402
from recipes.analysis.threshold_dynamics import BAND, TRACE, run_dynamics  # noqa: E402
from recipes.checks import cli

NEAR_ZERO = 0.1  # |mean lag-1 autocorrelation| the alternation counts as removed within


def group_name(u: float, window: int) -> str:
    return "PPO (U = 1)" if u == 1.0 else f"U = {u:g}, window {window}"


def per_run(runs: list[Run], band: float) -> pd.DataFrame:
    """One row per complete run: its group, seed, final test return and (U < 1) dynamics."""
    rows = []
    for run in runs:
        if run.status != "complete":
            continue
        row = {
            "group": group_name(run.uncertainty, run.window),
            "U": run.uncertainty,
            "window": run.window,
            "seed": run.seed,
            "final_test_return": final_test(run, run.horizon),
            "path": str(run.path),
        }
        if run.uncertainty < 1:
            dyn = run_dynamics(run, band)
            row.update({k: dyn[k] for k in ("lag1_autocorrelation", "within_band", "pu_mean")})
        rows.append(row)
    return pd.DataFrame(rows).sort_values(["U", "window", "seed"], ascending=[False, True, True])


def mean_ci(values) -> tuple[float, float, float]:
    values = np.asarray(values, dtype=float)
    low, high = stats.bootstrap_ci(values, np.mean)
    return float(values.mean()) if values.size else float("nan"), low, high


def fmt_ci(estimate: float, low: float, high: float, digits: int = 2, sign: str = "") -> str:
    if np.isnan(low):
        return f"{estimate:{sign}.{digits}f} (too few runs for an interval)"
    return f"{estimate:{sign}.{digits}f} [{low:{sign}.{digits}f}, {high:{sign}.{digits}f}]"


def dynamics_lines(table: pd.DataFrame, band: float, near_zero: float) -> list[str]:
    gated = table[table.U < 1]
    lines = [
        "## Does the window remove the alternation?",
        "",
        f"Per run, its second half: PU's lag-1 autocorrelation and the share of batches with "
        f"|PU − U| ≤ {band:g}. Mean over seeds [95 % bootstrap interval]. *Removed*: the "
        f"interval of the mean autocorrelation lies inside ±{near_zero:g}, *alternating*: below "
        "0, *persistent*: above 0 (PU drifts over batches); the difference to "
        "window 1 is the windowed group's mean less window 1's, with a stratified bootstrap "
        "interval.",
        "",
        f"| group | runs | lag-1 autocorrelation of PU | batches within ±{band:g} of U | "
        "mean PU | alternation |",
        "|---|---:|---|---|---:|---|",
    ]
    paper = {}
    for name, group in gated.groupby("group", sort=False):
        ac = mean_ci(group.lag1_autocorrelation)
        inside = mean_ci(group.within_band)
        low, high = ac[1], ac[2]
        if np.isnan(low):
            verdict = "undecided (too few runs)"
        elif -near_zero < low and high < near_zero:
            verdict = "removed"
        elif high < 0:
            verdict = "alternating"
        elif low > 0:
            verdict = "persistent (PU drifts over batches)"
        else:
            verdict = "undecided at 95 %"
        lines.append(
            f"| {name} | {len(group)} | {fmt_ci(*ac, sign='+')} | {fmt_ci(*inside)} | "
            f"{group.pu_mean.mean():.3f} | {verdict} |"
        )
        if group.window.iloc[0] == 1:
            paper[group.U.iloc[0]] = group
    for name, group in gated.groupby("group", sort=False):
        base = paper.get(group.U.iloc[0])
        if group.window.iloc[0] == 1 or base is None:
            continue
        est, low, high = stats.difference_ci(
            group.lag1_autocorrelation, base.lag1_autocorrelation, np.mean
        )
        reduced = "undecided (too few runs)" if np.isnan(low) else (
            "reduced" if low > 0 else "increased" if high < 0 else "undecided at 95 %"
        )  # fmt: skip
        lines += [
            "",
            f"{name} against window 1: the autocorrelation's difference "
            f"{fmt_ci(est, low, high, sign='+')}: the alternation is **{reduced}**.",
        ]
    return lines


def return_lines(table: pd.DataFrame) -> list[str]:
    lines = [
        "## Does the window change the final test return?",
        "",
        "| group | runs | IQM [95 %] | mean | min | max |",
        "|---|---:|---|---:|---:|---:|",
    ]
    groups = {
        name: g.final_test_return.to_numpy() for name, g in table.groupby("group", sort=False)
    }
    for name, values in groups.items():
        low, high = stats.bootstrap_ci(values)
        lines.append(
            f"| {name} | {values.size} | {fmt_ci(stats.iqm(values), low, high, 0)} | "
            f"{values.mean():,.0f} | {values.min():,.0f} | {values.max():,.0f} |"
        )
    lines += [
        "",
        "| comparison | P(improvement) [95 %] | rank test p | verdict |",
        "|---|---|---:|---|",
    ]
    for name, group in table.groupby("group", sort=False):
        window, u = int(group.window.iloc[0]), float(group.U.iloc[0])
        if window == 1:
            continue
        x = group.final_test_return.to_numpy()
        for other in (group_name(u, 1), group_name(1.0, 1)):
            if other not in groups:
                continue
            est, low, high = stats.probability_of_improvement_ci(x, groups[other])
            p = stats.rank_test(x, groups[other])
            lines.append(
                f"| {name} over {other} | {fmt_ci(est, low, high)} | {p:.3f} | "
                f"**{stats.verdict_improvement(low, high, p)}** |"
            )
    return lines


def plot(runs: list[Run], table: pd.DataFrame, out: Path) -> None:
    """PU per batch of the lowest seed of each gated group over its last ``TRACE`` iterations;
    each run's lag-1 autocorrelation; each run's final test return, per group."""
    fig, (trace, scatter, returns) = plt.subplots(1, 3, figsize=(15, 3.8))
    names = list(dict.fromkeys(table.group))
    for i, name in enumerate(names):
        rows = table[table.group == name]
        if rows.U.iloc[0] < 1:
            first = rows.sort_values("seed").iloc[0]
            run = next(r for r in runs if str(r.path) == first.path)
            last = run.metrics.iloc[-TRACE:]
            trace.plot(last.iteration, last.posterior_uncertainty, lw=0.9, marker=".", ms=3,
                       color=f"C{i}", label=f"{name}, seed {first.seed}")  # fmt: skip
            scatter.scatter([i] * len(rows), rows.lag1_autocorrelation, s=16, color=f"C{i}")
        returns.scatter([i] * len(rows), rows.final_test_return, s=16, color=f"C{i}")
        returns.plot([i - 0.25, i + 0.25], [stats.iqm(rows.final_test_return)] * 2, "k-", lw=2)
    gated_u = sorted(set(table.U[table.U < 1]))
    for u in gated_u:
        trace.axhline(u, color="grey", ls="--", lw=0.8)
    trace.set_title(f"PU per batch, the last {TRACE} (dashed: U)")
    trace.set_xlabel("iteration")
    trace.legend(fontsize=7, loc="lower left")
    scatter.axhline(0, color="grey", lw=0.8)
    scatter.set_title("lag-1 autocorrelation of PU, per run")
    returns.set_title("final test return, per run (bar: IQM)")
    for axis in (scatter, returns):
        axis.set_xticks(range(len(names)), [n.replace(", ", "\n") for n in names], fontsize=7)
    save_figure(fig, out, "window_study")


def write_study(
    runs_dir: Path,
    baseline: Path | None,
    out: Path,
    *,
    band: float = BAND,
    near_zero: float = NEAR_ZERO,
    seeds: int | None = None,
) -> Path:
    """``out/WINDOW_STUDY.md``, its figure and ``out/per_run.csv``."""
    runs = discover(runs_dir) + (discover(baseline) if baseline is not None else [])
    if len({r.env for r in runs}) > 1:
        raise ValueError(f"runs of several envs: {sorted({r.env for r in runs})}; give one task")
    table = per_run(runs, band)
    if table.empty:
        raise ValueError(f"no complete run under {runs_dir}")
    out.mkdir(parents=True, exist_ok=True)
    table.drop(columns="path").to_csv(out / "per_run.csv", index=False)
    plot(runs, table, out)
    unfinished = [r for r in runs if r.status != "complete"]
    command = f"python recipes/analysis/window_study.py {runs_dir}"
    command += f" --baseline {baseline}" if baseline is not None else ""
    command += f" --out {out}" + (f" --seeds {seeds}" if seeds else "")
    coverage = [
        f"| {name} | {len(g)}" + (f" of {seeds}" if seeds else "") + " |"
        for name, g in table.groupby("group", sort=False)
    ]
    text = [
        f"# Threshold with memory: {runs_dir}",
        "",
        f"`{command}`; {runs[0].env}, final test return at horizon {runs[0].horizon}.",
        "",
        "| group | complete runs |",
        "|---|---:|",
        *coverage,
        "",
        f"Not complete (not counted): {len(unfinished)}"
        + (
            ": " + ", ".join(f"{r.path.name} ({r.status})" for r in unfinished)
            if unfinished
            else ""
        )
        + ".",
        "",
        *dynamics_lines(table, band, near_zero),
        "",
        *return_lines(table),
        "",
        "![PU per batch, its autocorrelation and the final return](window_study.png)",
        "",
    ]
    path = out / "WINDOW_STUDY.md"
    path.write_text("\n".join(text))
    return path


def main(argv: list[str] | None = None) -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_dir", type=Path)
    parser.add_argument("--baseline", type=Path, default=None, help="runs of window 1 and PPO")
    parser.add_argument("--out", type=Path, default=None, help="defaults to RUNS_DIR")
    parser.add_argument("--band", type=float, default=BAND, help="|PU - U| counted on target")
    parser.add_argument("--near-zero", type=float, default=NEAR_ZERO)
    parser.add_argument("--seeds", type=cli.count, default=None, help="seeds expected per group")
    args = parser.parse_args(argv)
    for path in (args.runs_dir, args.baseline):
        if path is not None and not path.is_dir():
            cli.refuse(f"{path} is not a directory")
    try:
        path = write_study(args.runs_dir, args.baseline, args.out or args.runs_dir,
                           band=args.band, near_zero=args.near_zero, seeds=args.seeds)  # fmt: skip
    except ValueError as err:
        cli.refuse(str(err))
    print(f"window study: {path} (figure: {path.with_name('window_study.png')}, per run: "
          f"{path.with_name('per_run.csv')})")  # fmt: skip


if __name__ == "__main__":
    main()
