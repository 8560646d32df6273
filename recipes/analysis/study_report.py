"""Report of a task x U x seeds study, judged with rliable's statistics (Agarwal et al. 2021).

Written by ``recipes/analysis/report.py`` for a sweep laid out as ``SWEEP_DIR/<task>/<run>/``:

    python recipes/analysis/report.py results/mujoco-v5/runs --out results/mujoco-v5 \\
        --random results/mujoco-v5/random.csv --seeds 5

Figures (PNG and PDF): ``learning_curves`` (test return vs frames per task, mean over seeds
with a 95 % bootstrap band), ``final_test_return`` (IQM per task and U with a 95 % bootstrap
CI, seeds as points), ``aggregate`` (IQM and mean of normalised scores over all tasks, with
stratified-bootstrap CIs), ``performance_profile`` (fraction of runs above each normalised
score) and ``probability_of_improvement`` (of each U over PPO, per task and averaged).

A score is normalised per task as (x - random) / (PPO's IQM on the task - random), with the
random policy's mean test return from ``--random`` (``recipes/analysis/random_baseline.py --out``).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from recipes.analysis import stats
from recipes.analysis.sweep_runs import (
    Run,
    fmt,
    label,
    missing_rows,
    per_run_section,
    per_run_table,
    save_figure,
)

PPO = 1.0
# Published PPO test returns at 1M frames (earlier MuJoCo versions: v3 for the SB3 zoo, v4 for
# CleanRL), keyed by the task's name without its version.
PUBLISHED = {
    "Hopper": [("SB3 zoo", 2410.0, None)],
    "Walker2d": [("SB3 zoo", 3479.0, None), ("CleanRL", 2288.0, 572.0)],
    "HalfCheetah": [("SB3 zoo", 5819.0, None)],
    "Ant": [("SB3 zoo", 1327.0, None)],
}


def load_random(path: Path | None) -> dict[str, float]:
    """The random policy's mean test return per env name (empty without a file)."""
    if path is None or not path.exists():
        return {}
    table = pd.read_csv(path)
    return dict(zip(table.env, table.return_mean.astype(float)))


def coverage(runs: list[Run], tasks, us, seeds) -> tuple[pd.DataFrame, list[str]]:
    """Complete runs per (task, U) cell, and the rows of a table of the runs that are not
    complete (one row each) or missing (consecutive seeds of a cell in one row)."""
    by_key = {(r.task, r.uncertainty, r.seed): r for r in runs}
    counts, flagged = {}, []
    for task, u in itertools.product(tasks, us):
        cell = [by_key.get((task, u, s)) for s in seeds]
        counts[(task, u)] = sum(r is not None and r.status == "complete" for r in cell)
        for s, run in zip(seeds, cell):
            if run is not None and run.status != "complete":
                note = "; ".join(run.notes)
                flagged.append(f"| {task} | {label(u)} | {s} | {run.status} | {note} |")
        missing = [(u, s) for s, run in zip(seeds, cell) if run is None]
        flagged += [
            f"| {task} | {label(u)} | {which.split('=')[1]} | missing | no run directory{n} |"
            for _, which, n in missing_rows(missing)
        ]
    table = pd.DataFrame(
        [[counts[(t, u)] for u in us] for t in tasks], index=tasks, columns=[label(u) for u in us]
    )
    return table, flagged


def normalise(table: pd.DataFrame, random: dict[str, float]) -> tuple[pd.DataFrame, dict]:
    """Adds ``normalised``: (test - random) / (PPO's IQM on the task - random). Returns the table
    and, per task, (random, PPO IQM); a task without a random score or PPO runs gets NaN."""
    constants = {}
    table = table.copy()
    table["normalised"] = np.nan
    for task, group in table.groupby("task"):
        env = group.env.iloc[0]
        ppo = group[group.U == PPO].test.to_numpy()
        rand = random.get(env, math.nan)
        top = stats.iqm(ppo) if len(ppo) else math.nan
        constants[task] = (env, rand, top)
        if not (math.isnan(rand) or math.isnan(top)) and top != rand:
            table.loc[group.index, "normalised"] = (group.test - rand) / (top - rand)
    return table, constants


def scores(table: pd.DataFrame, tasks, u: float, column: str = "test") -> list[np.ndarray]:
    return [table[(table.task == t) & (table.U == u)][column].dropna().to_numpy() for t in tasks]


# --------------------------------------------------------------------------- figures
def _grid(n: int):
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def plot_learning_curves(complete: list[Run], tasks, us, horizon: int, out: Path) -> None:
    fig, axes = _grid(len(tasks))
    for ax, task in zip(axes, tasks):
        for i, u in enumerate(us):
            curves = [
                r.tests[r.tests.horizon == horizon].set_index("frames").test_return_mean
                for r in complete
                if r.task == task and r.uncertainty == u
            ]
            if not curves:
                continue
            frame = pd.concat(curves, axis=1, join="inner")  # the evaluation points all runs share
            mean, low, high = stats.mean_band(frame.to_numpy().T)
            ax.plot(frame.index, mean, color=f"C{i}", label=f"{label(u)} ({len(curves)})")
            ax.fill_between(frame.index, low, high, color=f"C{i}", alpha=0.2, lw=0)
        ax.set_title(task)
        ax.set_xlabel("frames")
        ax.set_ylabel(f"test return (horizon {horizon})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Test return: mean over seeds (runs in brackets), 95 % bootstrap band")
    save_figure(fig, out, "learning_curves")


def plot_final(table: pd.DataFrame, tasks, us, horizon: int, out: Path) -> None:
    fig, axes = _grid(len(tasks))
    for ax, task in zip(axes, tasks):
        for i, u in enumerate(us):
            x = scores(table, [task], u)[0]
            if len(x):
                center, (low, high) = stats.iqm(x), stats.bootstrap_ci(x)
                err = None if math.isnan(low) else [[center - low], [high - center]]
                ax.errorbar([i], [center], yerr=err, fmt="s", color="k", capsize=5, zorder=3)
                jitter = np.linspace(-0.15, 0.15, len(x)) if len(x) > 1 else [0.0]
                ax.scatter(i + np.asarray(jitter), x, color=f"C{i}", alpha=0.7, s=16, zorder=2)
        ax.set_xticks(range(len(us)), [label(u) for u in us], fontsize=8)
        ax.set_title(task)
        ax.set_ylabel(f"final test return (horizon {horizon})")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Final test return: IQM with 95 % bootstrap CI (squares), seeds (points)")
    save_figure(fig, out, "final_test_return")


def _interval_panel(ax, rows: list[tuple[str, float, float, float]], xlabel: str, ref=None):
    for i, (_, est, low, high) in enumerate(rows):
        err = None if math.isnan(low) else [[est - low], [high - est]]
        ax.errorbar([est], [i], xerr=err, fmt="o", color=f"C{i % 10}", capsize=4)
    ax.set_yticks(range(len(rows)), [r[0] for r in rows])
    if ref is not None:
        ax.axvline(ref, color="k", lw=0.8, ls="--")
    ax.set_xlabel(xlabel)
    ax.grid(alpha=0.3, axis="x")


def plot_aggregate(aggregates: dict, us, out: Path) -> None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 0.6 * len(us) + 1.6))
    _interval_panel(left, [(label(u), *aggregates[u]["iqm"]) for u in us], "IQM", ref=1.0)
    _interval_panel(right, [(label(u), *aggregates[u]["mean"]) for u in us], "mean", ref=1.0)
    fig.suptitle("Normalised test return over all tasks (1 = PPO's IQM), stratified-bootstrap CI")
    save_figure(fig, out, "aggregate")


def plot_profiles(normalised: pd.DataFrame, tasks, us, out: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    # from 0 to past the best run (at least 2 = twice PPO's IQM), in steps of 0.025
    top = max(2.0, math.ceil(normalised.normalised.max() * 4) / 4)
    thresholds = np.linspace(0.0, top, int(round(top * 40)) + 1)
    for i, u in enumerate(us):
        fraction, low, high = stats.performance_profile(
            scores(normalised, tasks, u, "normalised"), thresholds
        )
        ax.plot(thresholds, fraction, color=f"C{i}", label=label(u))
        ax.fill_between(thresholds, low, high, color=f"C{i}", alpha=0.2, lw=0)
    ax.set_xlabel("normalised test return τ (1 = PPO's IQM on the task)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_title("Performance profiles, 95 % stratified-bootstrap bands")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out, "performance_profile")


def plot_improvement(improvement: dict, tasks, challengers, out: Path) -> None:
    width = max(6.5, 4.5 * len(challengers))
    fig, axes = plt.subplots(1, len(challengers), figsize=(width, 3.4), squeeze=False)
    for ax, u in zip(axes[0], challengers):
        rows = [(t, *improvement[(t, u)]) for t in tasks] + [("average", *improvement[("*", u)])]
        _interval_panel(ax, rows, f"P({label(u)} > PPO)", ref=0.5)
        ax.set_xlim(-0.02, 1.02)
    fig.suptitle("P(improvement over PPO), 95 % stratified-bootstrap CI")
    save_figure(fig, out, "probability_of_improvement")


# --------------------------------------------------------------------------- report
def return_digits(returns) -> int:
    """Decimals for a task's returns: none from 10 up (MuJoCo's hundreds and thousands),
    else enough for three significant figures of the largest (VMAS's returns of a few units)."""
    top = float(np.nanmax(np.abs(np.asarray(returns, dtype=float)))) if len(returns) else 0.0
    if not math.isfinite(top) or top == 0.0 or top >= 10:
        return 0
    return 2 - math.floor(math.log10(top))


def _ci(est: float, low: float, high: float, digits: int = 0) -> str:
    return f"{fmt(est, digits)} [{fmt(low, digits)}, {fmt(high, digits)}]"


def _published(task_env: str, center: float, low: float, high: float) -> str:
    """Our PPO's IQM and its CI against each published number for the task."""
    stem = task_env.split("-v")[0]
    entries = PUBLISHED.get(stem)
    if not entries:
        return "no published PPO number at 1M frames in this table"
    parts = []
    for source, value, sd in entries:
        text = f"{source} {value:,.0f}" + (f" ± {sd:,.0f}" if sd else "")
        if math.isnan(low):
            side = "lower" if center < value else "higher"
            parts.append(f"{text}: ours is {side} (IQM only, too few runs for a CI)")
        elif high < value:
            parts.append(f"{text}: **ours is lower** (the whole CI lies below)")
        elif low > value:
            parts.append(f"{text}: ours is higher (the whole CI lies above)")
        else:
            parts.append(f"{text}: within our CI")
    return "; ".join(parts)


def write_study_report(
    sweep_dir: Path, out: Path, runs: list[Run], tasks, us, seeds, horizon: int, random_path
) -> Path:
    random = load_random(random_path)
    counts, flagged = coverage(runs, tasks, us, seeds)
    grid = set(itertools.product(tasks, us, seeds))
    runs = [r for r in runs if (r.task, r.uncertainty, r.seed) in grid]  # outside it: not counted
    complete = [r for r in runs if r.status == "complete"]
    expected = len(grid)
    lines = [
        f"# PPO-UE study report: `{sweep_dir}`",
        "",
        f"Tasks: {', '.join(tasks)}. U: {', '.join(f'{u:g}' for u in us)} (1 is PPO). "
        f"Seeds expected per cell: {len(seeds)}. Final test return at horizon {horizon}.",
        "",
        f"Runs: {len(complete)} complete of {expected} expected, "
        f"{sum(r.status == 'unfinished' for r in runs)} unfinished, "
        f"{sum(r.status == 'failed' for r in runs)} failed, "
        f"{expected - len(runs)} missing. Only complete runs enter the statistics.",
        "",
        "Statistics (rliable, Agarwal et al. 2021): interquartile mean (IQM) with 95 % "
        "percentile-bootstrap CIs (5,000 resamples; over several tasks the bootstrap is "
        "stratified: each task's runs are resampled within the task); probability of improvement "
        "P(X > Y) + P(X = Y) / 2 over all pairs of runs, averaged over tasks for the aggregate. "
        f"No CI with fewer than {stats.MIN_RUNS} runs in a cell. Verdict: **helps** when the CI "
        "of P(improvement over PPO) lies above 0.5, **hurts** when below, else undecided; per "
        "task it also needs the exact two-sided rank (Mann-Whitney permutation) test of "
        "P(improvement) = 0.5 at p < 0.05, since a bootstrap CI shrinks to a point whenever "
        "the runs do not overlap (with 3 runs against 3 that happens by chance with p = 0.10); "
        f"the aggregate needs the stratified version of that test ({stats.SPLITS:,} random "
        "splits of each task's runs, within the task) at p < 0.05.",
        "",
        "## Coverage: complete runs per cell",
        "",
        "| task | " + " | ".join(counts.columns) + " |",
        "|---|" + "---:|" * len(counts.columns),
    ]
    lines += [f"| {t} | " + " | ".join(f"{c}/{len(seeds)}" for c in row) + " |"
              for t, row in counts.iterrows()]  # fmt: skip
    if flagged:
        lines += ["", "| task | U | seed | status | note |", "|---|---|---:|---|---|", *flagged]
    if not complete:
        lines += ["", "No complete run yet: nothing to report."]
        (out / "REPORT.md").write_text("\n".join(lines) + "\n")
        return out / "REPORT.md"

    table, constants = normalise(per_run_table(complete, horizon, None, 0.0), random)
    present = [t for t in tasks if t in set(table.task)]
    challengers = [u for u in us if u != PPO]
    # the aggregate needs every U and a normalisation on a task
    agg_tasks = [
        t
        for t in present
        if all(len(scores(table, [t], u)[0]) for u in us) and not math.isnan(constants[t][1])
    ]
    lines += [
        "",
        "## Normalisation",
        "",
        "| task | env | random policy (100 episodes) | PPO's IQM |",
        "|---|---|---:|---:|",
    ]
    lines += [f"| {t} | {constants[t][0]} | {fmt(constants[t][1], 1)} | {fmt(constants[t][2], 1)} |"
              for t in present]  # fmt: skip

    improvement, rank_p = {}, {}
    lines += [
        "",
        f"## Per task (final test return, horizon {horizon})",
        "",
        "| task | U | runs | IQM [95 % CI] | mean ± std | normalised IQM | "
        "P(improvement over PPO) [95 % CI] | rank test p | IQM − PPO's [95 % CI] | verdict |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for task in present:
        ppo = scores(table, [task], PPO)[0]
        digits = return_digits(table[table.task == task].test.dropna())
        for u in us:
            x = scores(table, [task], u)[0]
            if not len(x):
                lines.append(f"| {task} | {label(u)} | 0 | — | — | — | — | — | — | no runs |")
                continue
            sd = fmt(x.std(ddof=1), digits) if len(x) > 1 else "—"
            norm = scores(table, [task], u, "normalised")[0]
            cells = [_ci(stats.iqm(x), *stats.bootstrap_ci(x), digits),
                     f"{fmt(x.mean(), digits)} ± {sd}",
                     fmt(stats.iqm(norm), 2) if len(norm) else "—"]  # fmt: skip
            if u != PPO and len(ppo):
                poi = stats.probability_of_improvement_ci(x, ppo)
                improvement[(task, u)] = poi
                rank_p[(task, u)] = stats.rank_test(x, ppo)
                cells += [_ci(*poi, 2), fmt(rank_p[(task, u)], 3),
                          _ci(*stats.difference_ci(x, ppo), digits),
                          stats.verdict_improvement(*poi[1:], rank_p[(task, u)])]  # fmt: skip
            else:
                cells += ["—", "—", "—", "—"]
            lines.append(f"| {task} | {label(u)} | {len(x)} | " + " | ".join(cells) + " |")

    aggregates = {}
    lines += [
        "",
        "## Aggregate over tasks (normalised test return)",
        "",
        f"Tasks in the aggregate: {', '.join(agg_tasks) or 'none'}"
        + (
            f"; left out (a U without complete runs, or no random score): "
            f"{', '.join(t for t in tasks if t not in agg_tasks)}."
            if len(agg_tasks) < len(tasks)
            else "."
        ),
        "",
        "| U | runs | IQM [95 % CI] | mean [95 % CI] | average P(improvement over PPO) [95 % CI] "
        "| stratified rank test p | verdict |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    if agg_tasks:
        for u in us:
            norm = scores(table, agg_tasks, u, "normalised")
            aggregates[u] = {
                "iqm": stats.aggregate_ci(norm, stats.iqm),
                "mean": stats.aggregate_ci(norm, np.mean),
            }
            cells = [_ci(*aggregates[u]["iqm"], 2), _ci(*aggregates[u]["mean"], 2)]
            if u != PPO:
                xs, ys = scores(table, agg_tasks, u), scores(table, agg_tasks, PPO)
                poi = stats.average_probability_of_improvement_ci(xs, ys)
                improvement[("*", u)] = poi
                rank_p[("*", u)] = stats.stratified_rank_test(xs, ys)
                cells += [_ci(*poi, 2), fmt(rank_p[("*", u)], 3),
                          stats.verdict_improvement(*poi[1:], rank_p[("*", u)])]  # fmt: skip
            else:
                cells += ["—", "—", "—"]
            runs_u = sum(len(s) for s in norm)
            lines.append(f"| {label(u)} | {runs_u} | " + " | ".join(cells) + " |")

    lines += ["", "## Verdicts", ""]
    for u in challengers:
        per_task = [
            f"{t}: {stats.verdict_improvement(*improvement[(t, u)][1:], rank_p[(t, u)])}"
            for t in present
            if (t, u) in improvement
        ]
        overall = (
            stats.verdict_improvement(*improvement[("*", u)][1:], rank_p[("*", u)])
            if ("*", u) in improvement
            else "no aggregate"
        )
        lines.append(
            f"- {label(u)} against PPO: overall **{overall}**; " + "; ".join(per_task) + "."
        )

    published = [t for t in present if PUBLISHED.get(constants[t][0].split("-v")[0])]
    if published:  # the MuJoCo tasks; a VMAS scenario has none
        lines += [
            "",
            "## Our PPO (U = 1) beside published PPO at 1M frames",
            "",
            "| task | ours: IQM [95 % CI] (runs) | published |",
            "|---|---:|---|",
        ]
        for task in present:
            ppo = scores(table, [task], PPO)[0]
            if len(ppo):
                ours = (stats.iqm(ppo), *stats.bootstrap_ci(ppo))
                lines.append(
                    f"| {task} | {_ci(*ours, return_digits(ppo))} ({len(ppo)}) | "
                    f"{_published(constants[task][0], *ours)} |"
                )
        lines += [
            "",
            "Published numbers: SB3 rl-baselines3-zoo benchmark (v3 tasks), CleanRL "
            "`ppo_continuous_action.py` (v4, 3 seeds). Ours run the v5 tasks.",
        ]
    figures = ["learning_curves", "final_test_return"]
    if agg_tasks:
        figures += ["aggregate", "performance_profile"]
    if challengers and any(k[0] == "*" for k in improvement):
        figures.append("probability_of_improvement")
    lines += ["", f"Figures: {', '.join(f'`{name}`' for name in figures)} (PNG and PDF)."]
    lines += per_run_section(table, horizon, None)

    plot_learning_curves(complete, present, us, horizon, out)
    plot_final(table, present, us, horizon, out)
    if agg_tasks:
        plot_aggregate(aggregates, us, out)
        plot_profiles(table, agg_tasks, us, out)
    if challengers and any(k[0] == "*" for k in improvement):
        plot_improvement(improvement, agg_tasks, challengers, out)
    table.to_csv(out / "per_run.csv", index=False)
    (out / "REPORT.md").write_text("\n".join(lines) + "\n")
    return out / "REPORT.md"
