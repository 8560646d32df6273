"""Report of a U x seeds sweep: the paper's three figures with confidence intervals, and REPORT.md.

Written by ``recipes/analysis/report.py`` for a sweep laid out as ``SWEEP_DIR/<run>/``:

    python recipes/analysis/report.py results/walker2d-paper/runs-stock --out results/walker2d-paper --seeds 10

Reads every run directory under SWEEP_DIR (``config.yaml``, ``metrics.csv``, ``test.csv``),
flags missing, unfinished and failed runs (never silently dropping them) and writes, as PNG
and PDF: ``training_return`` (mean over seeds, 95 % bootstrap band), ``test_return`` (IQM
with 95 % bootstrap CI per U, seeds as points) and ``posterior_uncertainty`` (PU vs U with
y = x); and ``REPORT.md`` with a table per U and a check of each of the paper's claims.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats as sps  # noqa: E402

from recipes.analysis import stats  # noqa: E402
from recipes.analysis.sweep_runs import (  # noqa: E402
    SMOOTH,
    Run,
    fmt,
    label,
    missing_rows,
    per_run_section,
    per_run_table,
    save_figure,
    smoothed_train,
)

# The paper's orderings (Sec. 5): chains of (U, relation, U); 1.0 is PPO.
TEST_CLAIM = [
    (0.96, ">=", 0.98),
    (0.98, ">=", 0.9),
    (0.9, ">=", 0.8),
    (0.8, "~", 0.99),
    (0.99, ">=", 1.0),
]
TRAIN_CLAIM = [
    (0.98, ">=", 0.96),
    (0.96, ">=", 0.9),
    (0.9, "~", 1.0),
    (1.0, ">=", 0.99),
    (0.99, ">=", 0.8),
]


def check_chain(table: pd.DataFrame, column: str, claim, margin_frac: float = 0.1) -> list[str]:
    lines = ["| claim | IQM difference [95 % CI] | verdict |", "|---|---:|---|"]
    for a, rel, b in claim:
        xa = table[table.U == a][column].dropna().to_numpy()
        xb = table[table.U == b][column].dropna().to_numpy()
        if len(xa) == 0 or len(xb) == 0:
            lines.append(f"| {label(a)} {rel} {label(b)} | — | undecided (no runs) |")
            continue
        est, low, high = stats.difference_ci(xa, xb)
        if rel == ">=":
            verdict, sign = stats.verdict_at_least(low, high), "≥"
        else:
            margin = margin_frac * abs(stats.iqm(np.concatenate([xa, xb])))
            verdict, sign = stats.verdict_about_equal(low, high, margin), "≈"
            verdict += f" (margin ±{margin:,.0f})"
        lines.append(
            f"| {label(a)} {sign} {label(b)} | {fmt(est)} [{fmt(low)}, {fmt(high)}] | {verdict} |"
        )
    return lines


def spearman_ci(x: np.ndarray, y: np.ndarray, resamples: int = 5000, seed: int = 0):
    rho = float(sps.spearmanr(x, y).statistic)
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(resamples):
        i = rng.integers(0, len(x), len(x))
        if len(set(x[i])) > 1:
            values.append(sps.spearmanr(x[i], y[i]).statistic)
    return rho, float(np.nanquantile(values, 0.025)), float(np.nanquantile(values, 0.975))


# --------------------------------------------------------------------------- figures
def plot_training(runs: list[Run], us: list[float], out: Path) -> None:
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, u in enumerate(us):
        group = [r for r in runs if r.uncertainty == u]
        n = min(len(r.metrics) for r in group)
        curves = np.stack([smoothed_train(r).to_numpy()[:n] for r in group])
        frames = group[0].metrics.frames.to_numpy()[:n]
        mean, low, high = stats.mean_band(curves)
        ax.plot(
            frames,
            mean,
            color=f"C{i}",
            label=f"{label(u)} ({len(group)} seed{'s' if len(group) != 1 else ''})",
        )
        ax.fill_between(frames, low, high, color=f"C{i}", alpha=0.2, lw=0)
    ax.set_xlabel("frames")
    ax.set_ylabel(f"training return ({SMOOTH}-iteration mean)")
    ax.set_title("Training return: mean over seeds, 95 % bootstrap band")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out, "training_return")


def plot_test(table: pd.DataFrame, us: list[float], horizon: int, out: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, u in enumerate(us):
        x = table[table.U == u].test.dropna().to_numpy()
        low, high = stats.bootstrap_ci(x)
        center = stats.iqm(x)
        ax.errorbar(
            [i],
            [center],
            yerr=[[center - low], [high - center]] if not math.isnan(low) else None,
            fmt="s",
            color="k",
            capsize=5,
            ms=7,
            zorder=3,
        )
        jitter = np.linspace(-0.15, 0.15, len(x)) if len(x) > 1 else [0.0]
        ax.scatter(i + np.asarray(jitter), x, color=f"C{i}", alpha=0.7, s=18, zorder=2)
    ax.set_xticks(range(len(us)), [label(u) for u in us])
    ax.set_ylabel(f"final test return (horizon {horizon})")
    ax.set_title("Test return: IQM with 95 % bootstrap CI (squares), seeds (points)")
    ax.grid(alpha=0.3, axis="y")
    save_figure(fig, out, "test_return")


def plot_pu(table: pd.DataFrame, us: list[float], out: Path) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 5))
    lo, hi = min(us) - 0.02, 1.01
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="PU = U")
    ax.scatter(table.U, table.pu, alpha=0.5, s=15, color="C0", label="runs")
    means = table.groupby("U").pu.agg(["mean", "std"])
    ax.errorbar(means.index, means["mean"], yerr=means["std"], fmt="o", color="C3", capsize=4,
                label="mean ± std over seeds")  # fmt: skip
    ax.set_xlabel("ratio uncertainty level U")
    ax.set_ylabel("posterior ratio uncertainty PU (mean over iterations ≥ 2)")
    ax.set_title("Posterior uncertainty vs U")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out, "posterior_uncertainty")


# --------------------------------------------------------------------------- report
def write_report(
    sweep_dir: Path, out: Path, runs: list[Run], missing, horizon: int, extra: int | None, level
) -> Path:
    complete = [r for r in runs if r.status == "complete"]
    lines = [f"# PPO-UE sweep report: `{sweep_dir}`", ""]
    flagged = [r for r in runs if r.status != "complete"]
    lines += [
        f"Runs: {len(complete)} complete, {sum(r.status == 'unfinished' for r in runs)} unfinished, "
        f"{sum(r.status == 'failed' for r in runs)} failed, {len(missing)} missing from the grid. "
        "Only complete runs enter the statistics.",
        "",
    ]
    if flagged or missing:
        lines += ["| run | status | note |", "|---|---|---|"]
        lines += [f"| `{r.path.name}` | {r.status} | {'; '.join(r.notes)} |" for r in flagged]
        lines += [
            f"| U={u:g} {seeds} | missing | no run directory{note} |"
            for u, seeds, note in missing_rows(missing)
        ]
        lines.append("")
    if not complete:
        lines.append("No complete run yet: nothing to report.")
        (out / "REPORT.md").write_text("\n".join(lines) + "\n")
        return out / "REPORT.md"

    us = sorted({r.uncertainty for r in complete})
    table = per_run_table(complete, horizon, extra, level)
    if level is None or math.isnan(level):
        level = 0.0
    lines += [
        "Statistics: interquartile mean (IQM) over seeds with 95 % percentile-bootstrap "
        "confidence intervals (5,000 resamples, runs resampled within each U: rliable's "
        "stratified bootstrap for one task); probability of improvement P(X > Y) over all "
        "pairs of runs, with a stratified bootstrap CI.",
        "",
        f"## Per U (test horizon {horizon})",
        "",
        "| U | runs | test IQM [95 % CI] | test mean | test std | final training return "
        f"(mean of last {SMOOTH} it.) | frames to training return {level:,.0f} (median; reached) "
        "| PU mean ± std | P(improvement over PPO) [95 % CI] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    ppo = table[table.U == 1.0].test.to_numpy()
    for u in us:
        g = table[table.U == u]
        x = g.test.to_numpy()
        low, high = stats.bootstrap_ci(x)
        ftl = g.frames_to_level.to_numpy()
        reached = np.isfinite(ftl)
        ftl_text = (
            f"{fmt(float(np.median(ftl[reached])))} ({reached.sum()}/{len(ftl)})"
            if reached.any()
            else f"not reached (0/{len(ftl)})"
        )
        if u != 1.0 and len(ppo):
            p, plo, phi = stats.probability_of_improvement_ci(x, ppo)
            poi = f"{p:.2f} [{fmt(plo, 2)}, {fmt(phi, 2)}]"
        else:
            poi = "—"
        lines.append(
            f"| {label(u)} | {len(g)} | {fmt(stats.iqm(x))} [{fmt(low)}, {fmt(high)}] | "
            f"{fmt(x.mean())} | {fmt(x.std(ddof=1) if len(x) > 1 else float('nan'))} | "
            f"{fmt(g.train_final.mean())} | {ftl_text} | {g.pu.mean():.3f} ± "
            f"{fmt(g.pu.std(ddof=1) if len(g) > 1 else float('nan'), 3)} | {poi} |"
        )
    if extra and table.test_extra.notna().any():
        lines += [
            "",
            f"## Test return at the standard {extra}-step horizon",
            "",
            "For comparison with published PPO on Walker2d at 1M frames: CleanRL 2,288 ± 572 "
            "(v4, 3 seeds), SB3 zoo 3,479, openai/baselines 3,356 ± 323 (v2), Tianshou 3,589 ± 757.",
            "",
            "| U | runs | IQM [95 % CI] | mean ± std |",
            "|---|---:|---:|---:|",
        ]
        for u in us:
            x = table[table.U == u].test_extra.dropna().to_numpy()
            low, high = stats.bootstrap_ci(x)
            sd = x.std(ddof=1) if len(x) > 1 else float("nan")
            lines.append(
                f"| {label(u)} | {len(x)} | {fmt(stats.iqm(x))} [{fmt(low)}, {fmt(high)}] | "
                f"{fmt(x.mean())} ± {fmt(sd)} |"
            )

    lines += ["", "## The paper's claims", "", "Test return (final, IQM): "
              "0.96 ≥ 0.98 ≥ 0.9 ≥ 0.8 ≈ 0.99 ≥ PPO", ""]  # fmt: skip
    lines += check_chain(table, "test", TEST_CLAIM)
    lines += ["", "Training return (final, IQM): 0.98 ≥ 0.96 ≥ 0.9 ≈ PPO ≥ 0.99 ≥ 0.8", ""]
    lines += check_chain(table, "train_final", TRAIN_CLAIM)
    lines += [
        "",
        "Verdicts: `holds` when the 95 % CI of the IQM difference lies above 0 (for ≥) or within "
        "the margin (for ≈, ±10 % of the pooled IQM); `does not hold` when it lies entirely on "
        "the wrong side; otherwise `undecided at 95 %`.",
        "",
    ]
    if len(us) > 2:
        ftl = table.frames_to_level.replace(
            math.inf,
            table.frames_to_level[np.isfinite(table.frames_to_level)].max() * 10
            if np.isfinite(table.frames_to_level).any()
            else 1.0,
        )
        rho, rlo, rhi = spearman_ci(table.U.to_numpy(), ftl.to_numpy())
        verdict = "holds" if rlo > 0 else ("does not hold" if rhi < 0 else "undecided at 95 %")
        lines.append(
            f"Lower U converges faster (Spearman ρ between U and frames to a training return of "
            f"{level:,.0f}, runs that never reach it ranked last): ρ = {rho:.2f} "
            f"[{rlo:.2f}, {rhi:.2f}]: **{verdict}**."
        )
        means = table.groupby("U").pu.mean()
        fit = sps.linregress(means.index.to_numpy(), means.to_numpy())
        slope_lo = fit.slope - 1.96 * fit.stderr
        few = table.groupby("U").size().min() < stats.MIN_RUNS
        if few:
            verdict = f"undecided (fewer than {stats.MIN_RUNS} runs for some U)"
        else:
            verdict = "holds" if fit.rvalue**2 >= 0.95 and slope_lo > 0 else "does not hold"
        lines.append(
            f"\nPU linear in U (least squares on the per-U means): slope {fit.slope:.2f} ± "
            f"{1.96 * fit.stderr:.2f}, R² = {fit.rvalue**2:.3f}, mean |PU − U| = "
            f"{np.mean(np.abs(means.to_numpy() - means.index.to_numpy())):.3f}: **{verdict}** "
            "(criterion: R² ≥ 0.95 and a positive slope at 95 %)."
        )
    lines += [
        "",
        "Figures: `training_return.png`, `test_return.png`, `posterior_uncertainty.png` (and PDF).",
    ]
    lines += per_run_section(table, horizon, extra)
    plot_training(complete, us, out)
    plot_test(table, us, horizon, out)
    plot_pu(table, us, out)
    table.to_csv(out / "per_run.csv", index=False)
    (out / "REPORT.md").write_text("\n".join(lines) + "\n")
    return out / "REPORT.md"


def reference_section(
    table: pd.DataFrame,
    reference: pd.DataFrame,
    reference_dir: Path,
    horizon: int,
    extra: int | None,
) -> list[str]:
    """These runs against a reference set of the same experiment (another version of the
    code): per U and measure, each IQM against the other's 95 % CI, and U's probability of
    improvement over PPO in both sets."""
    lines = [
        f"## Against the reference runs `{reference_dir}`",
        "",
        "Per U present in both sets: the IQM of these runs and of the reference runs, each with "
        "its 95 % stratified-bootstrap CI, and whether each IQM lies inside the other's CI.",
        "",
        "| U | measure | runs (these / reference) | IQM here [95 % CI] | IQM reference [95 % CI] "
        "| here within reference CI | reference within CI here |",
        "|---|---|---:|---:|---:|---|---|",
    ]
    measures = [("test", f"test return, horizon {horizon}"), ("train_final", "training return")]
    if extra and table.test_extra.notna().any() and reference.test_extra.notna().any():
        measures.insert(1, ("test_extra", f"test return, horizon {extra}"))
    shared = sorted(set(table.U) & set(reference.U))
    for u in shared:
        for column, name in measures:
            x = table[table.U == u][column].dropna().to_numpy()
            y = reference[reference.U == u][column].dropna().to_numpy()
            (xl, xh), (yl, yh) = stats.bootstrap_ci(x), stats.bootstrap_ci(y)
            xi, yi = stats.iqm(x), stats.iqm(y)

            def inside(v, lo, hi):
                return "—" if np.isnan(lo) else ("yes" if lo <= v <= hi else "no")

            lines.append(
                f"| {label(u)} | {name} | {len(x)} / {len(y)} | {fmt(xi)} [{fmt(xl)}, {fmt(xh)}] "
                f"| {fmt(yi)} [{fmt(yl)}, {fmt(yh)}] | {inside(xi, yl, yh)} | {inside(yi, xl, xh)} |"
            )
    if 1.0 in shared:
        lines += [
            "",
            "Probability of improvement over PPO (U = 1), P(X > Y) over pairs of runs, and the "
            "IQM difference, each with a stratified-bootstrap 95 % CI:",
            "",
            "| U | measure | P(improvement) here | P(improvement) reference | IQM − PPO's here "
            "| IQM − PPO's reference |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for u in (v for v in shared if v != 1.0):
            for column, name in measures:
                cells = []
                for t in (table, reference):
                    x = t[t.U == u][column].dropna().to_numpy()
                    y = t[t.U == 1.0][column].dropna().to_numpy()
                    p, plo, phi = stats.probability_of_improvement_ci(x, y)
                    d, dlo, dhi = stats.difference_ci(x, y)
                    cells.append(
                        (
                            f"{p:.2f} [{fmt(plo, 2)}, {fmt(phi, 2)}]",
                            f"{fmt(d)} [{fmt(dlo)}, {fmt(dhi)}]",
                        )
                    )
                lines.append(
                    f"| {label(u)} | {name} | {cells[0][0]} | {cells[1][0]} | {cells[0][1]} "
                    f"| {cells[1][1]} |"
                )
    return lines + [""]
